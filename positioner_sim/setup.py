from glob import glob

from setuptools import find_packages, setup

package_name = 'positioner_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['data/*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/launch', glob('launch/*.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='positioner maintainers',
    maintainer_email='positioner@example.org',
    description='Physics of a single-action spring-diaphragm actuator with its I/P transducer, '
    'Table 1 presets, and the actuator_sim node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': ['actuator_sim = positioner_sim.actuator_sim_node:main'],
    },
)
