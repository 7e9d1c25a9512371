from setuptools import find_packages, setup

PACKAGE = 'pam_sim'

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
    description='Real-time simulator of the PAM arm and a virtual PIC on a pseudo-terminal.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'sim = pam_sim.sim_node:main',
            'virtual_pic = pam_sim.virtual_pic_node:main'
        ],
    },
)
