"""ament_python packaging: console scripts go to lib/dual_arm_sim (setup.cfg) so `ros2 run` finds them."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'dual_arm_sim'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', glob('config/*')),
    ],
    package_data={PACKAGE: []},
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='Dual-arm scheduler maintainers',
    maintainer_email='maintainers@dual-arm-scheduler.org',
    description='Simulated dual-arm cell, scenarios, motion-planning oracle and simulator node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'simulator = dual_arm_sim.ros.simulator:main',
        ],
    },
)
