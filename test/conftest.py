"""Test session set-up: keep every test's ROS traffic on this machine and off other runs' domains."""
from __future__ import annotations

import os
import random

# Before rclpy loads: discovery on localhost only, and a domain of this session's own so that
# concurrent test runs (and any other ROS graph on the machine) never see each other's topics.
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(1, 200)))
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
