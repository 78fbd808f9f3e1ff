"""ament_python package projective_servo: the non-metric core, its nodes, and sim_bridge."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'projective_servo'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'benchmarks']),
    package_data={'sim_bridge': ['urdf/*.urdf']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml') + glob('config/*.xml')),
        ('share/' + PACKAGE + '/config/robots', glob('config/robots/*.yaml')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='projective_servo maintainers',
    maintainer_email='maintainers@projective-servo.org',
    description='Non-metric visual servoing with an uncalibrated stereo rig.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'sim_node = sim_bridge.sim_node:main',
            'tracker_node = projective_servo.nodes.tracker_node:main',
            'calibrator_node = projective_servo.nodes.calibrator_node:main',
            'servo_node = projective_servo.nodes.servo_node:main',
            'recorder_node = projective_servo.nodes.recorder_node:main',
            'player_node = projective_servo.nodes.player_node:main',
            'projective-servo = projective_servo.cli:main',
        ],
    },
)
