# MicroPython user C module `tvude` (CMake-based ports):
#   make USER_C_MODULES=<codegen out>/usermod/micropython.cmake
add_library(usermod_tvude INTERFACE)

target_sources(usermod_tvude INTERFACE
    ${CMAKE_CURRENT_LIST_DIR}/modtvude.c
    ${CMAKE_CURRENT_LIST_DIR}/tvude_buffers.c
    ${CMAKE_CURRENT_LIST_DIR}/tvude_controller.c
    ${CMAKE_CURRENT_LIST_DIR}/tvude_codec.c
    ${CMAKE_CURRENT_LIST_DIR}/tvude_route.c
    ${CMAKE_CURRENT_LIST_DIR}/tvude_stats.c
    ${CMAKE_CURRENT_LIST_DIR}/tvude_feedback.c
    ${CMAKE_CURRENT_LIST_DIR}/../../tvude_gen.c
    ${CMAKE_CURRENT_LIST_DIR}/../../tvude.c
)

target_include_directories(usermod_tvude INTERFACE
    ${CMAKE_CURRENT_LIST_DIR}
    ${CMAKE_CURRENT_LIST_DIR}/../..
)

target_compile_options(usermod_tvude INTERFACE -ffp-contract=off)

target_link_libraries(usermod INTERFACE usermod_tvude)
