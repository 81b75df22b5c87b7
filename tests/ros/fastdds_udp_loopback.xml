<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS over UDP on 127.0.0.1 only, no shared memory: what conftest.fault_env gives the
     ROS tests that kill nodes (rmw_fastrtps adds shared memory whenever
     ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, so fault_env uses SUBNET with this whitelist). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="udp_loopback_only" is_default_profile="true">
    <rtps>
      <userTransports><transport_id>udp_loopback</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
