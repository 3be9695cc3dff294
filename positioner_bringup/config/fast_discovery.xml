<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS (rmw_fastrtps_cpp) participants that announce themselves every 0.25 s instead of every
  3 s. Opt in with FASTRTPS_DEFAULT_PROFILES_FILE=<this file> (docs/usage.md, "Discovery"); the
  test suite does (test/conftest.py), unless the variable is set already.

  Nodes started together often miss each other's first announcements and match only at the next
  periodic one. Only that period changes: the lease (20 s), the initial announcements and
  everything else stay Fast DDS's defaults. The cost: each participant sends its announcement (a
  few hundred bytes) to each other one 4 times a second instead of once every 3 s.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="positioner_fast_discovery" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement>
            <sec>0</sec>
            <nanosec>250000000</nanosec>
          </leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
