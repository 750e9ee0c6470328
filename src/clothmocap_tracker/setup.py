from setuptools import find_packages, setup

package_name = 'clothmocap_tracker'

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
    description='Pose tracker with cloth draping (fixed points, wind)',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'tracker_node = clothmocap_tracker.node:main',
        ],
    },
)
