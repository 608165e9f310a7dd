# Host unit tests (CMocka), run by CTest and by `make test`.
find_package(cmocka CONFIG REQUIRED) # Debian: libcmocka-dev
find_package(Threads REQUIRED)

add_library(rig_test_support STATIC json.c vectors.c)
target_include_directories(rig_test_support PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(rig_test_support PUBLIC rig_core PRIVATE rig_warnings)

foreach(name core vectors ring node can drivers)
  add_executable(test_${name} test_${name}.c)
  target_include_directories(test_${name} SYSTEM PRIVATE ${CMOCKA_INCLUDE_DIR})
  target_link_libraries(test_${name} PRIVATE rig_test_support rig_emul rig_drivers rig_core rig_warnings
                        ${CMOCKA_LIBRARIES} Threads::Threads m)
endforeach()

add_test(NAME core COMMAND test_core)
# The same JSON vectors tests/test_vectors.py checks the Python codec against.
add_test(NAME vectors COMMAND test_vectors ${RIG_VECTORS_DIR})
add_test(NAME ring COMMAND test_ring)
add_test(NAME node COMMAND test_node)
# C CAN frames against Python's rig.protocol.can.segment (protocol/vectors/can/frames.json).
add_test(NAME can COMMAND test_can ${RIG_VECTORS_DIR}/can/frames.json)
add_test(NAME drivers COMMAND test_drivers)
