<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS settings of the lprf graph (tools/env.sh points FASTRTPS_DEFAULT_PROFILES_FILE here).
     - Shared-memory transport with 64 MiB segments, then UDP: a 5 MP image (5 MB) fits one shared-memory
       message; over UDP it is fragmented and, best effort, mostly lost (measured: 1 % delivered at 30 fps).
     - Writers send heartbeats every 2 ms while they have unacknowledged data: reliable subscribers
       acknowledge on heartbeats (every 3 s by default), so `lprf bag play drain` would stall. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>lprf_shm</transport_id>
      <type>SHM</type>
      <segment_size>67108864</segment_size>
      <maxMessageSize>67108864</maxMessageSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>lprf_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="lprf_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>lprf_shm</transport_id>
        <transport_id>lprf_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
  <data_writer profile_name="lprf_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>2000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
