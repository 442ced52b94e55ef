# A firmware project of your own that links myogen's generated predictor.
#
# With find_package:
#   cmake -S . -B build -Dmyogen_DIR="$(myogen cmake-dir)" -DMYOGEN_GENERATED_DIR=$PWD/model/generated
# or with add_subdirectory:
#   cmake -S . -B build -DMYOGEN_CMAKE_DIR="$(myogen cmake-dir)" -DMYOGEN_GENERATED_DIR=$PWD/model/generated
# and, for the Cortex-M4, add -DCMAKE_TOOLCHAIN_FILE="$(myogen cmake-dir)/arm-none-eabi.cmake"
# (or your own toolchain file). Then: cmake --build build
cmake_minimum_required(VERSION 3.20)
project(myogen_user_example LANGUAGES C)

set(MYOGEN_CMAKE_DIR "" CACHE PATH "myogen's cmake directory for add_subdirectory (empty: find_package)")
if(MYOGEN_CMAKE_DIR)
  add_subdirectory("${MYOGEN_CMAKE_DIR}" myogen) # outside this tree: a binary directory is needed
else()
  find_package(myogen REQUIRED)
endif()

add_executable(example main.c)
target_link_libraries(example PRIVATE myogen::predictor)
set_target_properties(example PROPERTIES C_STANDARD 99)

if(CMAKE_CROSSCOMPILING)
  # No board here: newlib's system-call stubs, and main as the entry point.
  # A real firmware links its own startup code and linker script instead.
  target_link_options(example PRIVATE --specs=nosys.specs "LINKER:--entry=main")
endif()
