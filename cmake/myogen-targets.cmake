# myogen-targets.cmake - the library targets a firmware project links:
#
#   myogen::predictor  the generated predictor only: myogen.c, with the generated
#                      directory (myogen.h, myogen_model.h) as its include directory
#   myogen::app        firmware/core: the main loop (app.c, which defines main) and
#                      the board interface (board.h, record.h); links myogen::predictor
#
# Included by CMakeLists.txt (myogen's own images, or a project's
# add_subdirectory) and by myogenConfig.cmake (find_package). Reads:
#   MYOGEN_GENERATED_DIR   the generated directory (required)
#   MYOGEN_FIRMWARE_DIR    myogen's firmware/ directory (default: next to this file)
#   MYOGEN_EXTRA_DEFINES   ;-list of NAME or NAME=VALUE for the predictor and app
#   MYOGEN_WERROR          warnings in the generated code are errors (default ON)
# Each may be a cache entry (-D...) or a normal variable set before inclusion.
include_guard(GLOBAL)

# A cache entry with its documentation, unless the including project already set
# a normal variable of that name (which set(CACHE) would hide before CMake 3.21).
macro(_myogen_setting name type default doc)
  if(NOT DEFINED ${name} OR DEFINED CACHE{${name}})
    set(${name} "${default}" CACHE ${type} "${doc}")
  endif()
endmacro()

get_filename_component(_myogen_firmware_default "${CMAKE_CURRENT_LIST_DIR}/../firmware" ABSOLUTE)
_myogen_setting(MYOGEN_GENERATED_DIR PATH ""
  "Generated directory (myogen.h, myogen_model.h, myogen.c), made by myogen train or myogen generate")
_myogen_setting(MYOGEN_FIRMWARE_DIR PATH "${_myogen_firmware_default}" "myogen's firmware/ directory")
_myogen_setting(MYOGEN_EXTRA_DEFINES STRING ""
  "Extra preprocessor definitions for the predictor and app, a ;-list of NAME or NAME=VALUE (e.g. MYOGEN_PORTABLE)")
_myogen_setting(MYOGEN_WERROR BOOL ON
  "Compile the generated code with -Werror (a warning there is a bug in myogen: report it)")

# The files a generated directory holds (myogen.firmware.GENERATED_FILES checks the same).
set(MYOGEN_GENERATED_FILES myogen.h myogen_model.h myogen.c)
if(NOT MYOGEN_GENERATED_DIR)
  message(FATAL_ERROR "myogen: set MYOGEN_GENERATED_DIR to the directory made by `myogen train` "
    "(<model>/generated) or `myogen generate` (-DMYOGEN_GENERATED_DIR=<dir>)")
endif()
get_filename_component(MYOGEN_GENERATED_DIR "${MYOGEN_GENERATED_DIR}" ABSOLUTE BASE_DIR "${CMAKE_SOURCE_DIR}")
if(NOT IS_DIRECTORY "${MYOGEN_GENERATED_DIR}")
  message(FATAL_ERROR "myogen: MYOGEN_GENERATED_DIR ${MYOGEN_GENERATED_DIR} is not a directory")
endif()
foreach(_myogen_file IN LISTS MYOGEN_GENERATED_FILES)
  if(NOT EXISTS "${MYOGEN_GENERATED_DIR}/${_myogen_file}")
    message(FATAL_ERROR "myogen: MYOGEN_GENERATED_DIR ${MYOGEN_GENERATED_DIR} has no ${_myogen_file}: "
      "not a myogen generated directory")
  endif()
endforeach()
if(NOT EXISTS "${MYOGEN_FIRMWARE_DIR}/core/app.c")
  message(FATAL_ERROR "myogen: MYOGEN_FIRMWARE_DIR ${MYOGEN_FIRMWARE_DIR} has no core/app.c")
endif()
foreach(_myogen_define IN LISTS MYOGEN_EXTRA_DEFINES)
  if(NOT _myogen_define MATCHES "^[A-Za-z_][A-Za-z0-9_]*(=.*)?$")
    message(FATAL_ERROR "MYOGEN_EXTRA_DEFINES: '${_myogen_define}' is not NAME or NAME=VALUE")
  endif()
endforeach()

# The warnings the generated code and firmware/core are held to. They are
# PRIVATE: a project's own sources keep the project's flags.
set(MYOGEN_C_WARNINGS -Wall -Wextra -Wconversion)
set(_myogen_strict "")
if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  set(_myogen_strict ${MYOGEN_C_WARNINGS})
  if(MYOGEN_WERROR)
    list(APPEND _myogen_strict -Werror)
  endif()
endif()

function(_myogen_c99 target)
  set_target_properties(${target} PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
  target_compile_options(${target} PRIVATE ${_myogen_strict})
  target_compile_definitions(${target} PRIVATE ${MYOGEN_EXTRA_DEFINES})
endfunction()

# EXCLUDE_FROM_ALL: a project builds only the targets it links.
add_library(myogen_predictor STATIC EXCLUDE_FROM_ALL "${MYOGEN_GENERATED_DIR}/myogen.c")
add_library(myogen::predictor ALIAS myogen_predictor)
target_include_directories(myogen_predictor PUBLIC "${MYOGEN_GENERATED_DIR}")
_myogen_c99(myogen_predictor)
if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang" AND NOT APPLE)
  # The model ids (myogen.c) are read by `myogen verify`, not by code: keep
  # them through --gc-sections in whatever image links the predictor.
  target_link_options(myogen_predictor INTERFACE "LINKER:--undefined=myogen_model_id")
endif()

# An object library: main and the app buffers are always linked, like a source file.
add_library(myogen_app OBJECT EXCLUDE_FROM_ALL "${MYOGEN_FIRMWARE_DIR}/core/app.c")
add_library(myogen::app ALIAS myogen_app)
target_include_directories(myogen_app PUBLIC "${MYOGEN_FIRMWARE_DIR}/core")
target_link_libraries(myogen_app PUBLIC myogen_predictor)
_myogen_c99(myogen_app)

unset(_myogen_firmware_default)
unset(_myogen_file)
unset(_myogen_define)
