from glob import glob

from setuptools import find_packages, setup

package_name = 'clothmocap_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.xml')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
        ('bin', ['bin/clothmocap']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='clothmocap developers',
    maintainer_email='clothmocap@example.com',
    description='The clothmocap command-line tool, bag player and recorder, DDS profiles',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'player = clothmocap_bringup.player:main',
            'recorder = clothmocap_bringup.recorder:main',
            'clothmocap = clothmocap_bringup.cli:main',
        ],
    },
)
