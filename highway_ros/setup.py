from setuptools import find_packages, setup

package_name = 'highway_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools', 'highway_common', 'numpy>=1.26'],
    extras_require={'ros': ['ros-jazzy-rclpy[fastrtps]', 'ros-jazzy-common-interfaces']},
    zip_safe=True,
    maintainer='Highway DQN maintainers',
    maintainer_email='maintainers@highway-dqn.dev',
    description='ROS 2 runtime of the node graph: QoS, stamps, ticks, conversions, health.',
    license='Apache-2.0',
)
