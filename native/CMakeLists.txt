cmake_minimum_required(VERSION 3.16)
project(kinect_mocap_native LANGUAGES CXX)

# OniCAPI.h does not compile as C (typedef _OniDevice* OniDeviceHandle): everything is C++.
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()
set(KM_WARNINGS -Wall -Wextra -Werror)

# Debian/Ubuntu: apt-get install libopenni2-dev (headers in /usr/include/openni2, libOpenNI2.so).
find_path(OPENNI2_INCLUDE_DIR OniCAPI.h PATH_SUFFIXES openni2 HINTS ENV OPENNI2_INCLUDE)
find_library(OPENNI2_LIBRARY NAMES OpenNI2 HINTS ENV OPENNI2_REDIST)
if(NOT OPENNI2_INCLUDE_DIR OR NOT OPENNI2_LIBRARY)
  message(FATAL_ERROR "OpenNI2 not found: install libopenni2-dev (or set OPENNI2_INCLUDE / OPENNI2_REDIST)")
endif()

add_library(openni2 INTERFACE)
target_include_directories(openni2 SYSTEM INTERFACE ${OPENNI2_INCLUDE_DIR})
target_link_libraries(openni2 INTERFACE ${OPENNI2_LIBRARY})

find_package(Threads REQUIRED)

add_executable(kinect-mocap-helper
  src/helper_main.cpp
  src/options.cpp
  src/openni_source.cpp
  src/nite_loader.cpp
  src/nite_frame.cpp
  src/preview.cpp
  src/raw_recorder.cpp
  src/stream_server.cpp)
target_include_directories(kinect-mocap-helper PRIVATE include src)
target_compile_options(kinect-mocap-helper PRIVATE ${KM_WARNINGS})
# NiTE2 is never linked: it is dlopen()ed from the path given with --nite.
target_link_libraries(kinect-mocap-helper PRIVATE openni2 Threads::Threads ${CMAKE_DL_LIBS})

# The NiTE2 test double, broken variants of it for the helper's failure paths, and one with NiTE
# 2.3's struct layout.
option(KM_BUILD_TEST_DOUBLE "build libFakeNiTE2.so, the NiTE2 test double" ON)
if(KM_BUILD_TEST_DOUBLE)
  function(km_fake_nite name)
    add_library(${name} SHARED test_double/fake_nite2.cpp)
    target_include_directories(${name} PRIVATE src)
    target_compile_options(${name} PRIVATE ${KM_WARNINGS} -fvisibility=hidden)
    target_compile_definitions(${name} PRIVATE ${ARGN})
    target_link_libraries(${name} PRIVATE openni2)
  endfunction()
  km_fake_nite(FakeNiTE2)
  km_fake_nite(FakeNiTE2_WrongVersion FAKE_NITE_VERSION_MAJOR=2 FAKE_NITE_VERSION_MINOR=9)
  km_fake_nite(FakeNiTE2_NoStartTracking FAKE_NITE_OMIT_START_TRACKING)
  km_fake_nite(FakeNiTE2_Layout23 FAKE_NITE_LAYOUT_23)
  km_fake_nite(FakeNiTE2_Layout23Claims22 FAKE_NITE_LAYOUT_23 FAKE_NITE_VERSION_MINOR=2)
endif()

install(TARGETS kinect-mocap-helper RUNTIME DESTINATION bin)
