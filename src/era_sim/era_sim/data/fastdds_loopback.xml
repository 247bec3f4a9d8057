<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of the ERA workspace: one UDPv4 transport on the loopback
  interface and none of the builtin ones, so every DDS socket is bound to
  127.0.0.1 and nothing goes through shared memory (a SIGKILLed node's
  /dev/shm files crashed the next participant now and then; see
  era_sim/dds.py). era_sim.dds.configure_loopback and env.sh point
  FASTDDS_DEFAULT_PROFILES_FILE here unless the user set one, with
  ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT so that rmw_fastrtps uses this
  profile as it is (under LOCALHOST it adds the shared-memory transport).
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
    </transport_descriptors>
    <participant profile_name="era_loopback" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>era_udp_loopback</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <!-- no XTypes type information in discovery, so no peer ever asks this participant for a
             type (ROS matches on the type name and its own type hash): Fast DDS 3.2.3 answered such a
             TypeLookup request while the participant was being deleted and died of a segmentation
             fault (a sim_node refusing n:=99: 4 of 600 starts under load; see era_sim/dds.py) -->
        <propertiesPolicy>
          <properties>
            <property><name>fastdds.type_propagation</name><value>disabled</value></property>
          </properties>
        </propertiesPolicy>
      </rtps>
    </participant>
  </profiles>
</dds>
