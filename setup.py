"""Setup for the grinding_force_estimator ament_python package.

install_requires is what the run-time nodes need from pip: numpy. rclpy and the ROS message
packages are deliberately NOT in it: on a robot PC they come from the ROS 2 Jazzy apt packages
(package.xml, rosdep); in development and CI from requirements-dev.txt. The simulator's and the
tools' Python libraries are extras (``pip install .[sim,tools]``; rosdep: GFE_SIM=1 /
GFE_TOOLS=1, see docs/ros.md).
"""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'grinding_force_estimator'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={PACKAGE: ['sim/*.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', glob('config/*.yaml')),
        (f'share/{PACKAGE}/models', glob('models/*')),
        (f'share/{PACKAGE}/launch', glob('launch/*.py')),
    ],
    install_requires=['numpy'],
    extras_require={
        'sim': ['mujoco', 'scipy'],
        'tools': ['torch', 'scipy', 'matplotlib', 'rosbags', 'mcap', 'mcap-ros2-support'],
    },
    zip_safe=True,
    maintainer='grinding_force_estimator maintainers',
    maintainer_email='maintainers@grinding-force-estimator.invalid',
    description='Drift-free grinding force estimation from F/T vibration frequency.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'gfe = grinding_force_estimator.cli:main',
            'force_estimator = grinding_force_estimator.nodes.force_estimator:main',
            'force_estimator_managed = '
            'grinding_force_estimator.nodes.force_estimator_managed:main',
            'impedance_controller = grinding_force_estimator.nodes.impedance_controller:main',
            'fake_ft_sensor = grinding_force_estimator.nodes.fake_ft_sensor:main',
        ],
    },
)
