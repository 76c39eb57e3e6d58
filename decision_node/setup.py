from setuptools import find_packages, setup

package_name = 'decision_node'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['policies/*.safetensors', 'policies/*.json']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools', 'highway_common', 'highway_ros', 'highway_gym', 'sim_node',
                      'planner_node', 'numpy>=1.26', 'scipy', 'pyyaml', 'torch>=2.9',
                      'safetensors', 'threadpoolctl', 'gymnasium>=1.0', 'tqdm', 'matplotlib'],
    extras_require={'ros': ['ros-jazzy-rclpy[fastrtps]', 'ros-jazzy-common-interfaces'],
                    'tensorboard': ['tensorboard'],
                    'tune': ['ray[tune]', 'optuna']},
    zip_safe=True,
    maintainer='Highway DQN maintainers',
    maintainer_email='maintainers@highway-dqn.dev',
    description='Observations, reward, Gymnasium environments and the DQN decision maker.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'dqn_policy = highway_ros.entry:dqn_policy',
            'highway-demo = decision_node.demo:main',
            'highway-train = decision_node.train:main',
            'highway-evaluate = decision_node.evaluate:main',
            'highway-plot = decision_node.plot:main',
            'highway-reproduce = decision_node.reproduce:main',
            'highway-sweep = decision_node.sweep:main',
            'highway-generalize = decision_node.generalize:main',
            'highway-distil = decision_node.distil:main',
            'highway-ensemble = decision_node.ensemble:main',
        ],
    },
)
