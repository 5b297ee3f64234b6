<?xml version="1.0" encoding="UTF-8" ?>
<!-- Used by `lprf bag play drain`: Fast DDS acknowledges reliable samples when it receives a heartbeat
     (every 3 s by default); a 2 ms heartbeat lets the player wait for each acknowledgement without stalling. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="lprf_bag_player" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>2000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
