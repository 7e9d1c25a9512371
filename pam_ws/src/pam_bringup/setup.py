import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'pam_bringup'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        (os.path.join('share', PACKAGE, 'launch'), glob('launch/*.launch.py')),
        (os.path.join('share', PACKAGE, 'config'), glob('config/*.yaml')),
        (os.path.join('share', PACKAGE, 'foxglove'), glob('foxglove/*.json')),
    ],
    install_requires=['setuptools'],
    extras_require={'test': ['pytest']},
    zip_safe=False,
    maintainer='PAM rig team',
    maintainer_email='pam-rig@example.com',
    description='The pam command, rig parameter files and launch files for the PAM suite.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [

        ],
    },
)
