from setuptools import find_packages, setup

package_name = 'highway_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', ['config/highway.yaml',
                                               'config/foxglove_layout.json',
                                               'config/highway.rviz']),
        ('share/' + package_name + '/launch', ['launch/highway.launch.py']),
    ],
    install_requires=['setuptools', 'highway_common', 'highway_ros', 'sim_node', 'planner_node',
                      'controller_node', 'decision_node', 'numpy>=1.26', 'pyyaml', 'pillow',
                      'mcap', 'mcap-ros2-support', 'rosbags', 'zstandard', 'lz4'],
    extras_require={'ros': ['ros-jazzy-rclpy[fastrtps]', 'ros-jazzy-common-interfaces'],
                    'foxglove': ['foxglove-sdk']},
    zip_safe=True,
    maintainer='Highway DQN maintainers',
    maintainer_email='maintainers@highway-dqn.dev',
    description='Parameters, launch file and graph tools for the highway DQN stack.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'highway-run = highway_bringup.run:main',
            'highway-record = highway_ros.entry:highway_record',
            'highway-replay = highway_bringup.replay:main',
            'highway-bag = highway_bringup.bag_tools:main',
            'bag_recorder = highway_ros.entry:bag_recorder',
            'foxglove_view = highway_ros.entry:foxglove_view',
            'graph_watch = highway_ros.entry:graph_watch',
            'discovery_server = highway_ros.entry:discovery_server',
        ],
    },
)
