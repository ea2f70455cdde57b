# MRPT's CDifodo on a TUM folder's depth PNGs: the yardstick for rvdslam's DIFODO.
# Built by bench/difodo_reference.py into bench/build/ (never committed).
cmake_minimum_required(VERSION 3.16)
project(difodo_reference CXX)

set(CMAKE_CXX_STANDARD 17)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(mrpt-vision REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(PNG REQUIRED IMPORTED_TARGET libpng)

add_executable(difodo_reference harness.cpp)
target_link_libraries(difodo_reference PRIVATE mrpt::vision PkgConfig::PNG)
