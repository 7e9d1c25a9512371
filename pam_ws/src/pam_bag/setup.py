from setuptools import find_packages, setup

PACKAGE = 'pam_bag'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
    ],
    install_requires=['setuptools'],
    extras_require={'test': ['pytest']},
    zip_safe=False,
    maintainer='PAM rig team',
    maintainer_email='pam-rig@example.com',
    description='MCAP recording, playback and inspection in the rosbag2 ros2 profile.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'recorder = pam_bag.record:entry',
            'player = pam_bag.play:entry'
        ],
    },
)
