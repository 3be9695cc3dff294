from glob import glob

from setuptools import find_packages, setup

package_name = 'positioner_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['data/*.yaml', 'hmi/static/*']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.xml')),
        ('share/' + package_name + '/launch', glob('launch/*.py')),
        ('share/' + package_name + '/foxglove', glob('foxglove/*.json')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='positioner maintainers',
    maintainer_email='positioner@example.org',
    description='Cell runner, bag recorder, parameter files, launch file and the positioner '
    'command line.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'positioner = positioner_bringup.cli:main',
            'bag_recorder = positioner_bringup.recorder_node:main',
            'plant_host = positioner_bringup.plant_host:main',
            'foxglove_bridge = positioner_bringup.foxglove_node:main',
        ],
    },
)
