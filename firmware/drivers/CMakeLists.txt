# Drivers against the HAL (no registers here either: the board's SPI comes in
# through rig_spi_t) and, beside them, their emulated peers.
add_library(rig_drivers STATIC adxl355.c as5047p.c rig_sensors.c)
target_include_directories(rig_drivers PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(rig_drivers PUBLIC rig_core PRIVATE rig_warnings)

add_library(rig_emul STATIC emul/adxl355_emul.c emul/as5047p_emul.c emul/disc_model.c emul/sine_q30.c)
target_include_directories(rig_emul PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/emul)
target_link_libraries(rig_emul PUBLIC rig_drivers PRIVATE rig_warnings)
