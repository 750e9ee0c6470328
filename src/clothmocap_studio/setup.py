from setuptools import find_packages, setup

package_name = 'clothmocap_studio'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='clothmocap developers',
    maintainer_email='clothmocap@example.com',
    description='Synthetic 4-camera studio rendering a subject in a skirt or shorts',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
        ],
    },
)
