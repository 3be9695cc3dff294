from glob import glob

from setuptools import find_packages, setup

package_name = 'positioner_autotune'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['data/*.yaml', 'data/*.csv']},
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
    description='Heterogenic autotuner: Algorithm 1 identification of T_up/T_down, rules R1-R8, '
    'and the positioner_autotune node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': ['positioner_autotune = positioner_autotune.autotune_node:main'],
    },
)
