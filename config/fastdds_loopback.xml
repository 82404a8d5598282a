<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile that keeps all DDS traffic on 127.0.0.1 (tests and the simulated cell).
  Selected with FASTRTPS_DEFAULT_PROFILES_FILE (and FASTDDS_DEFAULT_PROFILES_FILE).
  - one UDPv4 transport whitelisted to 127.0.0.1, no built-in transports (no SHM, no other NICs);
  - discovery by unicast to the initial peer 127.0.0.1; maxInitialPeersRange covers the
    participant IDs of every process of the cell (sim, bridge, sensor, control, recorder, CLI…).
  - ff_control's three per-sample monitoring topics (500 Hz, reliable): their writers keep a
    sample sent to a reliable reader "underway" for 5 ms (nackSupressionDuration, Fast DDS's
    default 0). With 0, every sample sent to each reliable reader (a recorder, `ros2 topic
    echo`, rosbag2, Foxglove) arms a zero-delay timer that wakes the writer's event thread
    and takes the writer's lock against the publishing thread (~2 wake-ups per sample per
    reader); with 5 ms it fires once per 5 ms. A NACK that arrives within 5 ms of a sample's
    send is ignored: a lost sample is repaired when the reader asks again, on the writer's
    next heartbeat (piggybacked, or the 3 s period), while it is still among the writer's 10
    kept samples (20 ms at 500 Hz); under heavy load a reliable reader may now miss one that
    it would have got. rmw_fastrtps loads a profile
    named after the topic for its writer and sets history, depth, reliability, durability and
    the publish mode from ROS QoS over it: only the writer times here take effect.
    Best-effort readers (tests' and tools' CellClient, the benches) see no change.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>loopback_udpv4</transport_id>
      <type>UDPv4</type>
      <maxInitialPeersRange>32</maxInitialPeersRange>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>

  <participant profile_name="ffcell_loopback" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>loopback_udpv4</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <metatrafficUnicastLocatorList>
          <locator>
            <udpv4>
              <address>127.0.0.1</address>
            </udpv4>
          </locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator>
            <udpv4>
              <address>127.0.0.1</address>
            </udpv4>
          </locator>
        </initialPeersList>
      </builtin>
      <defaultUnicastLocatorList>
        <locator>
          <udpv4>
            <address>127.0.0.1</address>
          </udpv4>
        </locator>
      </defaultUnicastLocatorList>
    </rtps>
  </participant>

  <data_writer profile_name="/ff_control/wrench_compensated">
    <times>
      <nackSupressionDuration>
        <sec>0</sec>
        <nanosec>5000000</nanosec>
      </nackSupressionDuration>
    </times>
  </data_writer>

  <data_writer profile_name="/ff_control/wrench_base">
    <times>
      <nackSupressionDuration>
        <sec>0</sec>
        <nanosec>5000000</nanosec>
      </nackSupressionDuration>
    </times>
  </data_writer>

  <data_writer profile_name="/ff_control/reduced_moments">
    <times>
      <nackSupressionDuration>
        <sec>0</sec>
        <nanosec>5000000</nanosec>
      </nackSupressionDuration>
    </times>
  </data_writer>
</profiles>
