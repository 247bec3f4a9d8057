<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of the ERA workspace: shared memory between processes on
  this machine, and UDP on the loopback interface only, so DDS sockets are
  bound to 127.0.0.1 rather than to every interface. env.sh and the test
  harness point FASTDDS_DEFAULT_PROFILES_FILE here unless the user set one;
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST keeps discovery on this machine.
  Under LOCALHOST rmw_fastrtps adds the shared-memory transport even to a
  profile without one, so it cannot be left out here. What a SIGKILLed node
  leaves in /dev/shm is removed by the next ERA node to start
  (era_sim.rosutil.clean_stale_fastdds_shm).
  To reach other machines, set FASTDDS_DEFAULT_PROFILES_FILE to your own
  profile (or to an empty value) and ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET.
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>era_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>era_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="era_loopback" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>era_shm</transport_id>
          <transport_id>era_udp_loopback</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
