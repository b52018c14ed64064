<?xml version="1.0" encoding="UTF-8" ?>
<!--
  cartpole_ros: the Fast DDS participant profile the nodes use when ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
  (cartpole_ros/ros/dds_transport.py; why: docs/reliability.md, "Stalls when participants join").

  The same reach as rmw_fastrtps' own LOCALHOST setting (loopback only, no multicast, 127.0.0.1 as the
  initial peer over 32 participant ids) but UDPv4 only: no shared-memory transport.  Fast DDS 2.14's SHM
  transport checks the health of a peer's port when it first sends to it, and that check can sleep
  healthy_check_timeout_ms / 3 = 333 ms while the participant's send lock is held, so every publish of the
  node waits behind it.  rmw_fastrtps adds its own SHM transport for LOCALHOST whatever a profile says,
  so the nodes hand rmw this profile with the range SYSTEM_DEFAULT instead.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>cartpole_loopback_udp</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="cartpole_loopback" is_default_profile="true">
      <rtps>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
        <userTransports><transport_id>cartpole_loopback_udp</transport_id></userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
    <!--
      Reliable writers announce what they sent (HEARTBEAT) every 100 ms instead of Fast DDS' 3 s, so a
      reader that lost packets (a recorder behind a flat-out lockstep loop: its UDP buffer overflowed)
      asks for them again within 0.1 s, long before the writer's history wraps, and a node's stop, which
      waits for every reader's acknowledgement (nodes/common.py, DELIVERY_S), takes 0.1 s, not 3 s.
      rmw still sets history, depth and reliability from the ROS QoS; only these times come from here.
    -->
    <data_writer profile_name="cartpole_loop_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
