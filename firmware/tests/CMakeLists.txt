# Host unit tests (CMocka), run by CTest and by `make test`.
find_package(cmocka CONFIG REQUIRED) # Debian: libcmocka-dev

add_library(rig_test_support STATIC json.c vectors.c)
target_include_directories(rig_test_support PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(rig_test_support PUBLIC rig_core PRIVATE rig_warnings)

foreach(name core vectors)
  add_executable(test_${name} test_${name}.c)
  target_include_directories(test_${name} SYSTEM PRIVATE ${CMOCKA_INCLUDE_DIR})
  target_link_libraries(test_${name} PRIVATE rig_test_support rig_core rig_warnings ${CMOCKA_LIBRARIES} m)
endforeach()

add_test(NAME core COMMAND test_core)
# The same JSON vectors tests/test_vectors.py checks the Python codec against.
add_test(NAME vectors COMMAND test_vectors ${RIG_VECTORS_DIR})
