<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS settings of every vital_nodes process (vital_nodes/__init__.py names this file in
     FASTRTPS_DEFAULT_PROFILES_FILE unless one is set already). ROS 2 QoS (reliability, history,
     depth, durability) still comes from vital/io/topics.py: this file sets only what ROS 2 QoS
     cannot say.

     heartbeatPeriod: a reliable writer's heartbeat is what tells a reader which samples it missed
     (a reader process that was not scheduled for a moment drops what arrived meanwhile). Fast DDS's
     default is 3 s, longer than a sensor topic's 2 s of history (depth 20 at 10 Hz), so a sample
     lost in transport was gone before the reader could ask for it again: measured, a subscriber
     process stopped for 1.5 s every 4 s lost 2 of 388 camera_info messages in 40 s with the default
     and none with 100 ms (docs/reliability.md). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="vital_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
