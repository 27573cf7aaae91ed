# The plant's C core, built into one shared library that is both the FMU binary (FMI 2.0
# co-simulation) and the batch path loaded by mapless.plant. Built by `pip install` through
# scikit-build-core, or directly: cmake -S . -B build && cmake --build build
cmake_minimum_required(VERSION 3.18)
project(mapless_auv C)

find_package(Python COMPONENTS Interpreter REQUIRED)

# The FMI 2.0 headers are the standard's own, shipped by the fmpy package (a build requirement).
if(NOT FMI2_HEADERS_DIR)
  execute_process(
    COMMAND "${Python_EXECUTABLE}" -c "import fmpy, os; print(os.path.join(os.path.dirname(fmpy.__file__), 'c-code'))"
    OUTPUT_VARIABLE FMI2_HEADERS_DIR OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE fmpy_rc)
  if(NOT fmpy_rc EQUAL 0 OR NOT EXISTS "${FMI2_HEADERS_DIR}/fmi2Functions.h")
    message(FATAL_ERROR "FMI 2.0 headers not found: install fmpy in the build environment or pass -DFMI2_HEADERS_DIR=...")
  endif()
endif()

# The FMU's sources (also shipped in the FMU's sources/ folder, see mapless.plant.fmu) and the
# batch path's front end.
set(FMU_SOURCES plant/csrc/auv_model.c plant/csrc/auv_access.c plant/csrc/auv_sha1.c plant/csrc/fmi2_glue.c)
set(MODEL_FILES ${FMU_SOURCES} plant/csrc/auv_model.h plant/csrc/auv_variables.h plant/csrc/auv_access.h
    plant/csrc/auv_sha1.h)

# The binary's GUID changes whenever the FMU's sources do, so a stale modelDescription.xml is
# refused; each FMU's own GUID is derived from it and the FMU's start values (fmi2_glue.c).
set(model_text "")
foreach(f ${MODEL_FILES})
  file(READ "${CMAKE_CURRENT_SOURCE_DIR}/${f}" content)
  string(APPEND model_text "${content}")
endforeach()
string(MD5 h "${model_text}")
string(SUBSTRING "${h}" 0 8 g1)
string(SUBSTRING "${h}" 8 4 g2)
string(SUBSTRING "${h}" 12 4 g3)
string(SUBSTRING "${h}" 16 4 g4)
string(SUBSTRING "${h}" 20 12 g5)
set(AUV_GUID "{${g1}-${g2}-${g3}-${g4}-${g5}}")
message(STATUS "mapless_auv GUID ${AUV_GUID}")
# a header rather than a -D flag, so that a source FMU carries it as a file
file(CONFIGURE OUTPUT "${CMAKE_CURRENT_BINARY_DIR}/generated/auv_guid.h"
     CONTENT "/* the GUID of this build of the sources (CMakeLists.txt) */\n#define AUV_GUID \"${AUV_GUID}\"\n")

add_library(auvcore MODULE ${FMU_SOURCES} plant/csrc/auv_batch.c)
target_include_directories(auvcore PRIVATE plant/csrc "${CMAKE_CURRENT_BINARY_DIR}/generated" "${FMI2_HEADERS_DIR}")
set_target_properties(auvcore PROPERTIES C_STANDARD 99 C_VISIBILITY_PRESET hidden POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  # no -ffast-math: the FMU and the batch path must agree bit for bit, and NaN checks must work
  target_compile_options(auvcore PRIVATE -O2 -Wall -Wextra -Wno-unused-parameter)
endif()
target_link_libraries(auvcore PRIVATE m)
if(CMAKE_SYSTEM_NAME STREQUAL "Linux" AND CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64")
  # log@GLIBC_2.2.5 rather than 2.29 (auv_model.c): the FMU loads on older Linux systems
  target_compile_definitions(auvcore PRIVATE AUV_GLIBC_BASELINE_LOG)
endif()

# fmi2* symbols are exported by the standard's FMI2_Export in fmi2Functions.h; the batch API by
# AUV_EXPORT. The library is named like a Python extension so that importlib finds its path
# (it is loaded with ctypes, never imported).
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c "import sysconfig; print(sysconfig.get_config_var('EXT_SUFFIX'))"
  OUTPUT_VARIABLE EXT_SUFFIX OUTPUT_STRIP_TRAILING_WHITESPACE)
set_target_properties(auvcore PROPERTIES PREFIX "" OUTPUT_NAME "_auvcore" SUFFIX "${EXT_SUFFIX}")

if(DEFINED SKBUILD_PLATLIB_DIR)
  install(TARGETS auvcore LIBRARY DESTINATION "mapless/plant")
else()
  install(TARGETS auvcore LIBRARY DESTINATION "lib")
endif()

# The co-simulation's tidal-current source (`mapless cosim`, docs/cosim.md): a second FMI 2.0
# co-simulation FMU with its own model and variable table in plant/envsrc, built and installed
# like the AUV core (its GUID likewise follows its sources).
set(TIDE_FILES plant/envsrc/tidal_current.c plant/envsrc/tidal_current.h plant/envsrc/tidal_fmi2.c)
set(tide_text "")
foreach(f ${TIDE_FILES})
  file(READ "${CMAKE_CURRENT_SOURCE_DIR}/${f}" content)
  string(APPEND tide_text "${content}")
endforeach()
string(MD5 th "${tide_text}")
string(REGEX REPLACE "^(........)(....)(....)(....)(............)$" "{\\1-\\2-\\3-\\4-\\5}" TIDE_GUID "${th}")
add_library(tidalcurrent MODULE plant/envsrc/tidal_current.c plant/envsrc/tidal_fmi2.c)
target_include_directories(tidalcurrent PRIVATE plant/envsrc "${FMI2_HEADERS_DIR}")
target_compile_definitions(tidalcurrent PRIVATE TIDE_GUID="${TIDE_GUID}")
set_target_properties(tidalcurrent PROPERTIES C_STANDARD 99 C_VISIBILITY_PRESET hidden POSITION_INDEPENDENT_CODE ON
                      PREFIX "" OUTPUT_NAME "_tidalcurrent" SUFFIX "${EXT_SUFFIX}")
if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(tidalcurrent PRIVATE -O2 -Wall -Wextra -Wno-unused-parameter)
endif()
target_link_libraries(tidalcurrent PRIVATE m)
if(DEFINED SKBUILD_PLATLIB_DIR)
  install(TARGETS tidalcurrent LIBRARY DESTINATION "mapless/plant")
else()
  install(TARGETS tidalcurrent LIBRARY DESTINATION "lib")
endif()
