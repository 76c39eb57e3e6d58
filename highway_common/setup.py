from setuptools import find_packages, setup

package_name = 'highway_common'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools', 'numpy>=1.26', 'numba>=0.60', 'pyyaml'],
    zip_safe=True,
    maintainer='Highway DQN maintainers',
    maintainer_email='maintainers@highway-dqn.dev',
    description='ROS-free ground: kernel cache, parameters, world layout, scenarios, paths.',
    license='Apache-2.0',
)
