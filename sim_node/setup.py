from setuptools import find_packages, setup

package_name = 'sim_node'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools', 'highway_common', 'highway_ros', 'numpy>=1.26', 'pillow'],
    extras_require={'ros': ['ros-jazzy-rclpy[fastrtps]', 'ros-jazzy-common-interfaces']},
    zip_safe=True,
    maintainer='Highway DQN maintainers',
    maintainer_email='maintainers@highway-dqn.dev',
    description='Batched highway simulator core and its ROS 2 node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'highway_sim = highway_ros.entry:highway_sim',
        ],
    },
)
