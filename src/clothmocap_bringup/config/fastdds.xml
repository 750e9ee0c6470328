<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile of every clothmocap process on one machine (loaded through
  FASTRTPS_DEFAULT_PROFILES_FILE, see clothmocap_bringup/dds.py).

  Fast DDS's default shared-memory segment (about 512 KB) is smaller than one 640x480 rgb8
  image (921600 bytes): with it, best-effort image topics lose about a third of the frames and
  reliable ones queue up. This profile gives the shared-memory transport a 32 MiB segment (room
  for more than 30 such images in flight) and keeps UDPv4 for discovery and for peers that
  cannot share memory. The builtin transports are switched off so that only these two exist.

  Discovery: a participant announces itself 5 times 100 ms apart by default, then every 3 s.
  Seven processes starting at once on two cores missed each other's first announcements and
  met only at the next periodic one: the graph took 4.8 s to come up (clothmocap run, three
  runs), with the recorder finding some publishers 2 s after the others. With 30 initial
  announcements (3 s) it comes up in 3.0-3.2 s.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>clothmocap_shm</transport_id>
        <type>SHM</type>
        <!-- bytes: 32 MiB -->
        <segment_size>33554432</segment_size>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>clothmocap_udpv4</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>

    <participant profile_name="clothmocap_participant" is_default_profile="true">
      <rtps>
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
          <transport_id>clothmocap_shm</transport_id>
          <transport_id>clothmocap_udpv4</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
