from setuptools import find_packages, setup

package_name = 'positioner_bags'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='positioner maintainers',
    maintainer_email='positioner@example.org',
    description='Rosbag2 bags as Jazzy writes them: type store, metadata, writer, repair, reader.',
    license='Apache-2.0',
)
