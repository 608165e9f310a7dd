# Print an image's size (arm-none-eabi-size) and fail the build when it exceeds its budget.
#   cmake -DSIZE=arm-none-eabi-size -DELF=x.elf -DFLASH_MAX=bytes -DRAM_MAX=bytes -P size_check.cmake
# flash = text + data (the initialised data is stored in flash), ram = data + bss (stack included
# when the linker script reserves it in .bss/._stack).
execute_process(COMMAND ${SIZE} ${ELF} OUTPUT_VARIABLE out RESULT_VARIABLE rc)
if(NOT rc EQUAL 0)
  message(FATAL_ERROR "${SIZE} ${ELF} failed")
endif()
message(STATUS "\n${out}")
string(REGEX MATCH "\n[ \t]*([0-9]+)[ \t]+([0-9]+)[ \t]+([0-9]+)" _m "${out}")
set(text ${CMAKE_MATCH_1})
set(data ${CMAKE_MATCH_2})
set(bss ${CMAKE_MATCH_3})
math(EXPR flash "${text} + ${data}")
math(EXPR ram "${data} + ${bss}")
get_filename_component(name ${ELF} NAME)
message(STATUS "${name}: flash ${flash} B (budget ${FLASH_MAX}), RAM ${ram} B (budget ${RAM_MAX})")
if(flash GREATER FLASH_MAX OR ram GREATER RAM_MAX)
  message(FATAL_ERROR "${name} over its size budget: flash ${flash}/${FLASH_MAX} B, RAM ${ram}/${RAM_MAX} B")
endif()
