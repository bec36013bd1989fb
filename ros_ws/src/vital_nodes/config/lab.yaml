# Parameters of the lab's nodes, as lab.launch.py passes them (its launch arguments override the
# episode, camera size and recorder settings). The values shipped are the nodes' own defaults; copy
# this file, change what you need and pass it with `--ros-args --params-file FILE` (ros2 run) or
# `params_file:=FILE` (ros2 launch).
sim_node:
  ros__parameters:
    task: usb_plug          # usb_plug | rect_stack | cube_stack
    seed: 0
    pad: train              # gel pad: train | test
    real_time: true         # false: lockstep with the commander, publishing /clock
    goal_timeout: 1.0       # lockstep: seconds a step waits for its goal before holding
    auto_reset: false       # start the next seed when an episode ends

# camera_node as `ros2 run` names it; camera_node_<i> are the launch file's camera processes
camera_node:
  ros__parameters:
    height: 240
    width: 320
    publish_raw: true       # image_raw (rgb8) beside image_raw/compressed (JPEG)

camera_node_0:
  ros__parameters:
    height: 240
    width: 320
    publish_raw: true       # image_raw (rgb8) beside image_raw/compressed (JPEG)

camera_node_1:
  ros__parameters:
    height: 240
    width: 320
    publish_raw: true       # image_raw (rgb8) beside image_raw/compressed (JPEG)

gelsight_node:
  ros__parameters:
    publish_preview: true   # the rgb8 LAB preview beside the 32FC3 strain map

teleop_node:
  ros__parameters:
    operator: scripted      # scripted | keyboard | vr
    rate_hz: 10.0           # keyboard and vr sampling rate
    scale: 1.0              # goal motion per controller motion
    vr_host: 127.0.0.1
    vr_port: 8765
    vr_certfile: ""         # with vr_keyfile: HTTPS / WSS (WebXR in a headset needs it)
    vr_keyfile: ""

recorder_node:
  ros__parameters:
    out: bags               # episodes go to <out>/<task>/episode_NNNN
    operator: scripted      # written to custom_data
    episodes: 0             # record at most this many (0: no limit)

replay_node:
  ros__parameters:
    rate: 1.0
    loop: false
    clock: false
    mode: topics            # topics | goals (re-execute on a live sim_node)
