# myogenConfig.cmake - find_package(myogen) for a firmware project:
#
#   cmake -S . -B build -Dmyogen_DIR="$(myogen cmake-dir)" \
#         -DMYOGEN_GENERATED_DIR=<dir made by myogen train/generate>
#
#   find_package(myogen REQUIRED)
#   target_link_libraries(app PRIVATE myogen::predictor)   # or myogen::app
#
# The targets are built from source with the project's own compiler and
# flags (see myogen-targets.cmake); nothing is installed or prebuilt.

# the generated code is C, whatever languages the project enabled
get_property(_myogen_languages GLOBAL PROPERTY ENABLED_LANGUAGES)
if(NOT "C" IN_LIST _myogen_languages)
  enable_language(C)
endif()
include("${CMAKE_CURRENT_LIST_DIR}/myogen-targets.cmake")
# For projects that do not use the targets: where the headers are.
set(myogen_INCLUDE_DIRS "${MYOGEN_GENERATED_DIR}" "${MYOGEN_FIRMWARE_DIR}/core")
