"""ament_python package setup for origami_ros.

Data files follow the ament layout so that ``ros2 run`` / ``ros2 launch`` find
them after ``colcon build``; the package also locates ``config/`` on its own
(see ``origami_ros.locate``) because wheel-only installs have no ament index.
"""
import os
import sys
from glob import glob

from setuptools import find_packages, setup

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from origami_ros.nodes import (  # the one node list (imports no rclpy)
    BACKEND_NODES,
    NODES,
    OPTIONAL_NODES,
)

package_name = 'origami_ros'


def checkpoint_files() -> list[tuple[str, list[str]]]:
    """Shipped checkpoints (without TensorBoard logs) -> share/origami_ros/checkpoints/..."""
    out = []
    for d in sorted(glob('checkpoints/*/*')):
        files = [f for f in sorted(glob(os.path.join(d, '*'))) if os.path.isfile(f)]
        if files:
            out.append((os.path.join('share', package_name, d), files))
    return out


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={'origami_ros.design': ['data/*.npz']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.json')),
        ('share/' + package_name + '/config/params', glob('config/params/*.yaml')),
        ('share/' + package_name + '/config/arm', glob('config/arm/*.yaml')),
        ('share/' + package_name + '/launch', glob('launch/*.py')),
    ] + checkpoint_files(),
    install_requires=['setuptools'],
    extras_require={'test': ['pytest']},
    zip_safe=False,
    maintainer='origami_ros developers',
    maintainer_email='dev@origami-ros.invalid',
    description=('Tendon-driven origami manipulator: forward model, RL co-optimisation, '
                 'ROS 2 nodes.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            # ROS 2 nodes (ros2 run origami_ros <name> after colcon build)
            *(f'{n} = origami_ros.nodes.{n}:main' for n in (*NODES, *OPTIONAL_NODES,
                                                           *BACKEND_NODES)),
            'origami-jog = origami_ros.cli.jog:main',
            # wheel-only equivalents of ros2 launch / topic echo / bag info
            'origami-bringup = origami_ros.cli.bringup:main',
            'origami-topic-echo = origami_ros.cli.topic_echo:main',
            'origami-bag-info = origami_ros.cli.bag_info:main',
            # offline tools
            'origami-train = origami_ros.cli.train:main',
            'origami-eval = origami_ros.cli.evaluate:main',
            'origami-paper = origami_ros.cli.paper:main',
            'origami-reach = origami_ros.cli.reach:main',
            'origami-sweep = origami_ros.cli.sweep:main',
            'origami-calibrate = origami_ros.cli.calibrate:main',
        ],
    },
)
