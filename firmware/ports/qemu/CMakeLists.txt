# QEMU mps2-an385 (Cortex-M3) image: the node, the drivers, their register models, the disc model.
add_executable(rig_qemu.elf main.c startup.c)
target_include_directories(rig_qemu.elf PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/../common)
target_link_libraries(rig_qemu.elf PRIVATE rig_emul rig_drivers rig_core rig_warnings)
target_link_options(rig_qemu.elf PRIVATE -T${CMAKE_CURRENT_SOURCE_DIR}/mps2.ld -nostartfiles --specs=nano.specs
                    --specs=nosys.specs -Wl,--gc-sections -Wl,-Map=rig_qemu.map)
set_target_properties(rig_qemu.elf PROPERTIES LINK_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/mps2.ld)
add_custom_command(TARGET rig_qemu.elf POST_BUILD
  COMMAND ${CMAKE_COMMAND} -DSIZE=${CMAKE_SIZE} -DELF=$<TARGET_FILE:rig_qemu.elf>
          -DFLASH_MAX=${RIG_QEMU_FLASH_MAX} -DRAM_MAX=${RIG_QEMU_RAM_MAX} -P ${PROJECT_SOURCE_DIR}/cmake/size_check.cmake
  VERBATIM)
