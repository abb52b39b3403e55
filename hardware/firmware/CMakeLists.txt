# Mbed OS 6 (mbed-tools) build of the rig firmware; see README.md.
# The host unit tests in test/ have their own Makefile and are not part of this target.
cmake_minimum_required(VERSION 3.19.0)

set(MBED_PATH ${CMAKE_CURRENT_SOURCE_DIR}/mbed-os CACHE INTERNAL "")
set(MBED_CONFIG_PATH ${CMAKE_CURRENT_BINARY_DIR} CACHE INTERNAL "")
set(APP_TARGET softpneu-firmware)

include(${MBED_PATH}/tools/cmake/app.cmake)

project(${APP_TARGET})

add_subdirectory(${MBED_PATH})

add_executable(${APP_TARGET})
mbed_configure_app_target(${APP_TARGET})
target_sources(${APP_TARGET}
    PRIVATE
        src/main.cpp
        core/cobs.cpp
        core/crc16.cpp
        core/device.cpp
        core/protocol.cpp
)
target_link_libraries(${APP_TARGET} PRIVATE mbed-baremetal)
mbed_set_post_build(${APP_TARGET})

option(VERBOSE_BUILD "Have a verbose build process")
if(VERBOSE_BUILD)
    set(CMAKE_VERBOSE_MAKEFILE ON)
endif()
