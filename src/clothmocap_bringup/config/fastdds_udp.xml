<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile without shared memory: UDPv4 only. For processes on different hosts (or in
  different network namespaces), where shared memory cannot carry the data, and for tests that
  must exercise the network path. Loaded through FASTRTPS_DEFAULT_PROFILES_FILE
  (clothmocap_bringup.dds.ros_env(profile='udp')).

  A 640x480 rgb8 image (921600 bytes) travels as about 15 UDP datagrams of up to 64 KB; the
  socket buffers are asked to hold several images (the kernel caps them at net.core.rmem_max /
  wmem_max).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>clothmocap_udpv4</transport_id>
        <type>UDPv4</type>
        <!-- bytes: 8 MiB -->
        <sendBufferSize>8388608</sendBufferSize>
        <receiveBufferSize>8388608</receiveBufferSize>
      </transport_descriptor>
    </transport_descriptors>

    <participant profile_name="clothmocap_participant_udp" is_default_profile="true">
      <rtps>
        <!-- 30 initial announcements 100 ms apart instead of 5: see fastdds.xml -->
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>30</count>
              <period>
                <nanosec>100000000</nanosec>
              </period>
            </initialAnnouncements>
          </discovery_config>
        </builtin>
        <userTransports>
          <transport_id>clothmocap_udpv4</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
