# Host port: the software-in-the-loop node on a pty (the unit tests are in ../../tests).
add_executable(rig_sil_node sil_node.c)
target_link_libraries(rig_sil_node PRIVATE rig_emul rig_drivers rig_core rig_warnings m)
