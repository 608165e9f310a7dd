# STM32G431 (Cortex-M4F, FDCAN): the board image. Builds and links; not run here.
add_executable(rig_stm32g431.elf board.c startup_stm32g431.c)
target_link_libraries(rig_stm32g431.elf PRIVATE rig_drivers rig_core rig_warnings)
target_link_options(rig_stm32g431.elf PRIVATE -T${CMAKE_CURRENT_SOURCE_DIR}/stm32g431.ld -nostartfiles
                    --specs=nano.specs --specs=nosys.specs -Wl,--gc-sections -Wl,-Map=rig_stm32g431.map)
set_target_properties(rig_stm32g431.elf PROPERTIES LINK_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/stm32g431.ld)
add_custom_command(TARGET rig_stm32g431.elf POST_BUILD
  COMMAND ${CMAKE_OBJCOPY} -O binary $<TARGET_FILE:rig_stm32g431.elf> rig_stm32g431.bin
  COMMAND ${CMAKE_COMMAND} -DSIZE=${CMAKE_SIZE} -DELF=$<TARGET_FILE:rig_stm32g431.elf>
          -DFLASH_MAX=${RIG_BOARD_FLASH_MAX} -DRAM_MAX=${RIG_BOARD_RAM_MAX} -P ${PROJECT_SOURCE_DIR}/cmake/size_check.cmake
  VERBATIM)
