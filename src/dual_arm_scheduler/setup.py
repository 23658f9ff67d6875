"""ament_python packaging: console scripts go to lib/dual_arm_scheduler (setup.cfg) so `ros2 run` finds them."""
import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'dual_arm_scheduler'


def data_tree(top: str) -> list[tuple[str, list[str]]]:
    """data_files entries that install `top/` (recursively) under share/<package>/."""
    entries = {}
    for path in sorted(glob(f'{top}/**/*', recursive=True)):
        if os.path.isfile(path):
            entries.setdefault(os.path.join('share', PACKAGE, os.path.dirname(path)), []).append(path)
    return sorted(entries.items())


setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        *data_tree('models'),
        *data_tree('benchmarks'),
        *data_tree('config'),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='Dual-arm scheduler maintainers',
    maintainer_email='maintainers@dual-arm-scheduler.org',
    description='Cooperative mTSP scheduling of two synchronized arms, and the ROS 2 nodes.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            # ROS executables (ros2 run dual_arm_scheduler <name>)
            'scheduler = dual_arm_scheduler.ros.scheduler:main',
            'executor = dual_arm_scheduler.ros.executor:main',
            'cost_predictor = dual_arm_scheduler.ros.cost_predictor:main',
            'bringup = dual_arm_scheduler.ros.bringup:main',
            'recorder = dual_arm_scheduler.ros.recorder:main',
            # command-line tools
            'dual-arm-labels = dual_arm_scheduler.learning.predictor.labels:main',
            'dual-arm-train-predictor = dual_arm_scheduler.learning.predictor.train:main',
            'dual-arm-predictor-report = dual_arm_scheduler.learning.predictor.report:main',
            'dual-arm-train-allocator = dual_arm_scheduler.learning.allocator.ppo:main',
            'dual-arm-imitate-allocator = dual_arm_scheduler.learning.allocator.imitation:main',
            'dual-arm-eval = dual_arm_scheduler.tools.evaluation:main',
            'dual-arm-calibrate = dual_arm_scheduler.tools.calibrate:main',
            'dual-arm-demo = dual_arm_scheduler.ros.demo:main',
            'dual-arm-cell-controller = dual_arm_scheduler.ros.cell_controller:main',
            'dual-arm-bag = dual_arm_scheduler.tools.bag:main',
        ],
    },
)
