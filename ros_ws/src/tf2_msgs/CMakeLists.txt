# tf2_msgs/msg/TFMessage alone, for environments without a ROS install (PyPI's ROS wheels have no
# tf2_msgs). Its definition is the standard one, so its type hash (RIHS01_e369d0f0...) and wire
# format are those of ROS 2 Jazzy's tf2_msgs: RViz, Foxglove and tf2 read what it carries. On a ROS
# install, which has the real package, skip this one (colcon build --packages-skip tf2_msgs).
cmake_minimum_required(VERSION 3.8)
project(tf2_msgs)
find_package(ament_cmake REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(rosidl_default_generators REQUIRED)
rosidl_generate_interfaces(${PROJECT_NAME} "msg/TFMessage.msg" DEPENDENCIES geometry_msgs)

# The PyPI wheels' CMake exports name the include folder of the Python that built them
# (/opt/python/...); drop folders that do not exist here (rosidl adds this Python's own).
get_property(imported DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(target IN LISTS imported)
  get_target_property(dirs ${target} INTERFACE_INCLUDE_DIRECTORIES)
  if(dirs)
    set(kept "")
    foreach(dir IN LISTS dirs)
      if(EXISTS "${dir}" OR dir MATCHES "^\\$<")
        list(APPEND kept "${dir}")
      endif()
    endforeach()
    set_target_properties(${target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${kept}")
  endif()
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
