cmake_minimum_required(VERSION 3.8)
project(clothmocap_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(shape_msgs REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Wind.msg"
  "msg/ClothMesh.msg"
  "msg/TrackingStatus.msg"
  DEPENDENCIES geometry_msgs shape_msgs std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
