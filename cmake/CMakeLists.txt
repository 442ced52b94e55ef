# myogen firmware images: the generated predictor + firmware/core + one board.
#
#   cmake -S <this dir> -B build \
#         -DCMAKE_TOOLCHAIN_FILE=<this dir>/arm-none-eabi.cmake \
#         -DMYOGEN_GENERATED_DIR=<dir with myogen.h, myogen_model.h, myogen.c> \
#         -DMYOGEN_BOARD=mk22|qemu -DCMAKE_BUILD_TYPE=Release
#   cmake --build build
#
# Produces, in the build directory:
#   mk22: myogen-mk22.elf .bin .hex .map, myogen-mk22.size.txt
#         (the build fails, and removes the images, unless the byte at 0x40C
#         of the .bin - the Flash Configuration Field's FSEC - is 0xFE)
#   qemu: myogen-qemu.elf .bin .map, myogen-qemu.size.txt
# plus one .su (-fstack-usage) and .ci (-fcallgraph-info) file per object.
#
# The generated predictor and firmware/core/app.c are compiled once, as the
# object library myogen_core, with the same flags whatever the board; only
# the board's own startup and driver files see board-specific definitions.
cmake_minimum_required(VERSION 3.20)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

project(myogen_firmware LANGUAGES C)

if(NOT CMAKE_C_COMPILER_ID STREQUAL "GNU" OR NOT CMAKE_SYSTEM_PROCESSOR STREQUAL "arm")
  message(FATAL_ERROR "myogen firmware: configure with "
    "-DCMAKE_TOOLCHAIN_FILE=${CMAKE_CURRENT_LIST_DIR}/arm-none-eabi.cmake")
endif()

# ---- options -----------------------------------------------------------------
set(MYOGEN_GENERATED_DIR "" CACHE PATH "Generated directory (myogen.h, myogen_model.h, myogen.c)")
set(MYOGEN_BOARD "mk22" CACHE STRING "Target board: mk22 or qemu")
set_property(CACHE MYOGEN_BOARD PROPERTY STRINGS mk22 qemu)
get_filename_component(_fw_default "${CMAKE_CURRENT_LIST_DIR}/../firmware" ABSOLUTE)
set(MYOGEN_FIRMWARE_DIR "${_fw_default}" CACHE PATH "myogen's firmware/ directory")
set(MYOGEN_SYSTEM_CORE_CLOCK "20971520" CACHE STRING
    "MK22 core clock in Hz that SysTick counts (reset default: FLL, ~20.97 MHz)")
set(MYOGEN_FCF_FOPT "0xFF" CACHE STRING "MK22 Flash Configuration Field FOPT byte (0x40D)")
# DANGEROUS: exists only to test the post-build FSEC check. Any value other
# than 0xFE can secure or permanently lock the MCU; such a build fails on purpose.
set(MYOGEN_FCF_FSEC "0xFE" CACHE STRING "MK22 FSEC byte (0x40C). DANGEROUS: keep 0xFE")
set(MYOGEN_OPT "" CACHE STRING
    "Optimisation flag for every source, replacing the build type's (-O0, -O1, -O2, -O3, -Os, -Og; empty: the build type's)")
set(MYOGEN_EXTRA_DEFINES "" CACHE STRING
    "Extra preprocessor definitions for every source, a ;-list of NAME or NAME=VALUE (e.g. MYOGEN_PORTABLE)")
set(MYOGEN_USER_SOURCES "" CACHE STRING
    "Your own C files (board drivers, application code) added to the image; their warnings are not fatal")

if(NOT MYOGEN_BOARD MATCHES "^(mk22|qemu)$")
  message(FATAL_ERROR "MYOGEN_BOARD must be mk22 or qemu, not '${MYOGEN_BOARD}'")
endif()
if(NOT MYOGEN_GENERATED_DIR)
  message(FATAL_ERROR "set -DMYOGEN_GENERATED_DIR=<directory made by myogen's code generator>")
endif()
get_filename_component(MYOGEN_GENERATED_DIR "${MYOGEN_GENERATED_DIR}" ABSOLUTE)
foreach(_f myogen.h myogen_model.h myogen.c)
  if(NOT EXISTS "${MYOGEN_GENERATED_DIR}/${_f}")
    message(FATAL_ERROR "${MYOGEN_GENERATED_DIR} has no ${_f}: not a myogen generated directory")
  endif()
endforeach()

if(MYOGEN_OPT AND NOT MYOGEN_OPT MATCHES "^-O[0123sg]?$")
  message(FATAL_ERROR "MYOGEN_OPT must be one of -O0 -O1 -O2 -O3 -Os -Og, not '${MYOGEN_OPT}'")
endif()
foreach(_d IN LISTS MYOGEN_EXTRA_DEFINES)
  if(NOT _d MATCHES "^[A-Za-z_][A-Za-z0-9_]*(=.*)?$")
    message(FATAL_ERROR "MYOGEN_EXTRA_DEFINES: '${_d}' is not NAME or NAME=VALUE")
  endif()
endforeach()

set(FW "${MYOGEN_FIRMWARE_DIR}")
set(BOARD_DIR "${FW}/boards/${MYOGEN_BOARD}")
set(IMAGE "myogen-${MYOGEN_BOARD}")

# ---- flags -------------------------------------------------------------------
# -O2 for Release (CMake's default would be -O3); debug info never reaches the
# flash, it only helps a debugger.
set(CMAKE_C_FLAGS_RELEASE "-O2 -DNDEBUG")
set(CMAKE_C_FLAGS_MINSIZEREL "-Os -DNDEBUG")
set(CMAKE_C_FLAGS_RELWITHDEBINFO "-O2 -DNDEBUG")
set(CMAKE_C_FLAGS_DEBUG "-Og")
if(MYOGEN_OPT)
  foreach(_cfg RELEASE MINSIZEREL RELWITHDEBINFO DEBUG)
    string(REGEX REPLACE "-O[0-9a-z]*" "${MYOGEN_OPT}" CMAKE_C_FLAGS_${_cfg} "${CMAKE_C_FLAGS_${_cfg}}")
  endforeach()
endif()
set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON) # compile_commands.json: lets tests compare the boards' core flags

set(MYOGEN_COMMON_OPTIONS -g -fno-common -fcallgraph-info=su)
# Warnings: the generated predictor, firmware/core and the board ports are
# compiled with every warning an error (the generated code must never build
# with a warning: one is a sign of a constant that does not fit its type).
# MYOGEN_USER_SOURCES get the same warnings, not fatal.
set(MYOGEN_WARNINGS -Wall -Wextra -Wconversion)
set(MYOGEN_STRICT_WARNINGS ${MYOGEN_WARNINGS} -Werror)

# ---- the predictor core: identical for every board -----------------------------
add_library(myogen_core OBJECT
  "${MYOGEN_GENERATED_DIR}/myogen.c"
  "${FW}/core/app.c")
target_include_directories(myogen_core PUBLIC "${MYOGEN_GENERATED_DIR}" "${FW}/core")
target_compile_options(myogen_core PRIVATE ${MYOGEN_COMMON_OPTIONS} ${MYOGEN_STRICT_WARNINGS})
target_compile_definitions(myogen_core PRIVATE ${MYOGEN_EXTRA_DEFINES})

# ---- the board image -----------------------------------------------------------
add_executable(${IMAGE}
  "${BOARD_DIR}/startup.c"
  "${BOARD_DIR}/board.c"
  ${MYOGEN_USER_SOURCES}
  $<TARGET_OBJECTS:myogen_core>)
target_include_directories(${IMAGE} PRIVATE "${MYOGEN_GENERATED_DIR}" "${FW}/core")
target_compile_options(${IMAGE} PRIVATE ${MYOGEN_COMMON_OPTIONS} ${MYOGEN_WARNINGS})
target_compile_definitions(${IMAGE} PRIVATE ${MYOGEN_EXTRA_DEFINES})
set_source_files_properties("${BOARD_DIR}/startup.c" "${BOARD_DIR}/board.c"
  PROPERTIES COMPILE_OPTIONS "-Werror")
set_target_properties(${IMAGE} PROPERTIES OUTPUT_NAME "${IMAGE}" SUFFIX ".elf")
target_link_options(${IMAGE} PRIVATE
  "-T${BOARD_DIR}/${MYOGEN_BOARD}.ld"
  "-Wl,-Map=${CMAKE_BINARY_DIR}/${IMAGE}.map,--cref"
  "-Wl,--print-memory-usage"
  # the model ids (myogen.c) are read by `myogen verify`, not by code: keep them
  "-Wl,--undefined=myogen_model_id")
set_property(TARGET ${IMAGE} APPEND PROPERTY LINK_DEPENDS "${BOARD_DIR}/${MYOGEN_BOARD}.ld")

if(MYOGEN_BOARD STREQUAL "mk22")
  target_compile_definitions(${IMAGE} PRIVATE
    SYSTEM_CORE_CLOCK=${MYOGEN_SYSTEM_CORE_CLOCK}u
    MYOGEN_FCF_FSEC=${MYOGEN_FCF_FSEC}
    MYOGEN_FCF_FOPT=${MYOGEN_FCF_FOPT})
  set(_hex ON)
else()
  set(_hex OFF)
endif()

# Post-build: .bin (+ .hex), size report, and for the MK22 the FSEC check.
add_custom_command(TARGET ${IMAGE} POST_BUILD
  COMMAND "${CMAKE_COMMAND}"
          "-DELF=$<TARGET_FILE:${IMAGE}>"
          "-DBOARD=${MYOGEN_BOARD}"
          "-DOBJCOPY=${CMAKE_OBJCOPY}"
          "-DSIZE=${CMAKE_SIZE}"
          "-DHEX=${_hex}"
          -P "${CMAKE_CURRENT_LIST_DIR}/postbuild.cmake"
  BYPRODUCTS "${CMAKE_BINARY_DIR}/${IMAGE}.bin" "${CMAKE_BINARY_DIR}/${IMAGE}.size.txt"
  COMMENT "${IMAGE}: .bin, size report, checks"
  VERBATIM)
