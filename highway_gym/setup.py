from setuptools import find_packages, setup

package_name = 'highway_gym'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools', 'highway_common', 'sim_node', 'planner_node',
                      'controller_node', 'numpy>=1.26', 'gymnasium>=1.0'],
    extras_require={'human': ['pygame']},
    zip_safe=True,
    maintainer='Highway DQN maintainers',
    maintainer_email='maintainers@highway-dqn.dev',
    description='Decision environment: observations, reward, actions, shield, Gymnasium envs.',
    license='Apache-2.0',
)
