<?xml version="1.0" encoding="UTF-8" ?>
<!--
  MASLAM's Fast DDS settings for robots on separate hosts over lossy links (README,
  "Robots on separate hosts"). ./maslam run hands this file to every process
  (FASTRTPS_DEFAULT_PROFILES_FILE) when discovery is subnet or static; the default
  single-host run (discovery localhost) keeps Fast DDS's own defaults.

  - UDPv4 only, at most 1400 bytes per datagram (maxMessageSize): a datagram then fits
    one Ethernet / Wi-Fi frame (1400 + 8 UDP + 20 IP < 1500 MTU), so a lost frame loses
    one fragment, repaired alone. Fast DDS's default (65500) sends ~44 IP fragments per
    datagram and loses all of it with any one of them. No shared-memory transport: two
    processes on one machine must not bypass the network under test.
  - heartbeatPeriod 100 ms on every reliable writer (default 3 s): a lost fragment is
    asked for again within one period, not three seconds after.
  - Participant announcements every second (default 3 s) after ten at start, 200 ms
    apart (default five, 100 ms): announcements are best effort, and a host that
    missed one under loss is found a second later, not three.
  - The history (keep last, its depth) stays in code, ros/qos.py: depth 1 for states
    (a newer state replaces an unacknowledged one: no backlog to repair), depth 10 for
    the services' requests and replies (rmw's default; one call at a time per client).
  maslam_robot.dds_timing reads maxMessageSize and heartbeatPeriod from this file to
  derive the run's timeouts.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>maslam_udp</transport_id>
        <type>UDPv4</type>
        <maxMessageSize>1400</maxMessageSize>
        <sendBufferSize>1048576</sendBufferSize>
        <receiveBufferSize>1048576</receiveBufferSize>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="maslam_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>10</count>
              <period>
                <sec>0</sec>
                <nanosec>200000000</nanosec>
              </period>
            </initialAnnouncements>
            <leaseAnnouncement>
              <sec>1</sec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
        <userTransports>
          <transport_id>maslam_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
    <data_writer profile_name="maslam_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>100000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
