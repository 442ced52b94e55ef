# arm-none-eabi.cmake - CMake toolchain file for myogen's Cortex-M4F images
# (NXP Kinetis MK22FN1M0 and QEMU mps2-an386), GNU Arm Embedded toolchain.
#
#   cmake -S cmake -B build -DCMAKE_TOOLCHAIN_FILE=cmake/arm-none-eabi.cmake ...
#
# The compiler is found on PATH; set ARM_TOOLCHAIN_DIR (the directory holding
# arm-none-eabi-gcc) to use another installation.

set(CMAKE_SYSTEM_NAME Generic)
set(CMAKE_SYSTEM_PROCESSOR arm)

set(ARM_TOOLCHAIN_DIR "" CACHE PATH "Directory of arm-none-eabi-gcc (empty: search PATH)")
set(_myogen_hint "")
if(ARM_TOOLCHAIN_DIR)
  set(_myogen_hint HINTS "${ARM_TOOLCHAIN_DIR}" NO_DEFAULT_PATH)
endif()
find_program(ARM_NONE_EABI_GCC arm-none-eabi-gcc ${_myogen_hint} REQUIRED)
get_filename_component(_myogen_bin "${ARM_NONE_EABI_GCC}" DIRECTORY)

set(CMAKE_C_COMPILER "${ARM_NONE_EABI_GCC}")
set(CMAKE_ASM_COMPILER "${ARM_NONE_EABI_GCC}")
find_program(CMAKE_OBJCOPY arm-none-eabi-objcopy HINTS "${_myogen_bin}" REQUIRED)
find_program(CMAKE_SIZE arm-none-eabi-size HINTS "${_myogen_bin}" REQUIRED)

# No operating system: test compilations make a library, they cannot link.
set(CMAKE_TRY_COMPILE_TARGET_TYPE STATIC_LIBRARY)

# Cortex-M4F, Thumb-2, single-precision FPU with the hard-float ABI.
set(MYOGEN_CPU_FLAGS "-mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16")

set(CMAKE_C_FLAGS_INIT
    "${MYOGEN_CPU_FLAGS} -ffunction-sections -fdata-sections -fstack-usage")
set(CMAKE_ASM_FLAGS_INIT "${MYOGEN_CPU_FLAGS}")
# No crt0 (each board has its own startup code); newlib-nano for the few
# libc routines the compiler may call (memcpy, memset); unused sections dropped.
set(CMAKE_EXE_LINKER_FLAGS_INIT
    "${MYOGEN_CPU_FLAGS} -nostartfiles --specs=nano.specs -Wl,--gc-sections")

# Search the host for programs only, never for target libraries or headers.
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_PACKAGE ONLY)
