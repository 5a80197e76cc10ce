cmake_minimum_required(VERSION 3.22)
project(stsr_msgs)

# Two ways in:
#  * colcon on a ROS 2 Jazzy install: the ament prefix comes from the sourced environment.
#  * pip (scikit-build-core, SKBUILD is set): ament_cmake and the rosidl generators come from the
#    ros-jazzy-* wheels, installed either in the target environment (--no-build-isolation) or in pip's
#    isolated build environment. Neither is on CMake's search path, so find the prefix that holds them.
if(DEFINED SKBUILD)
  execute_process(
    COMMAND "${Python_EXECUTABLE}" -c [=[
import pathlib, sys
import ament_package
# <prefix>/lib/python3.X/site-packages/ament_package/__init__.py -> <prefix>
candidates = [pathlib.Path(ament_package.__file__).resolve().parents[4], pathlib.Path(sys.prefix)]
found = [c for c in candidates if (c / "share" / "ament_cmake" / "cmake").is_dir()]
print(";".join(dict.fromkeys(str(c) for c in found)), end="")
]=]
    OUTPUT_VARIABLE STSR_AMENT_PREFIXES
    RESULT_VARIABLE _stsr_ament_found
  )
  if(NOT _stsr_ament_found EQUAL 0 OR STSR_AMENT_PREFIXES STREQUAL "")
    message(FATAL_ERROR
      "stsr_msgs: no ament_cmake found next to ament_package for ${Python_EXECUTABLE}. "
      "Install the ROS build wheels first (see the Makefile's MSGS_BUILD_DEPS) or build with colcon.")
  endif()
  list(PREPEND CMAKE_PREFIX_PATH ${STSR_AMENT_PREFIXES})
  # The rosidl generators look up the available typesupports in the ament resource index.
  set(_stsr_ament_env ${STSR_AMENT_PREFIXES})
  if(DEFINED ENV{AMENT_PREFIX_PATH})
    list(APPEND _stsr_ament_env $ENV{AMENT_PREFIX_PATH})
  endif()
  string(REPLACE ";" ":" _stsr_ament_env "${_stsr_ament_env}")
  set(ENV{AMENT_PREFIX_PATH} "${_stsr_ament_env}")
  message(STATUS "stsr_msgs: ament prefixes ${STSR_AMENT_PREFIXES}")
endif()

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/AgentObservation.msg"
  "msg/AgentAction.msg"
  "msg/EpisodeStatus.msg"
  "msg/AgentDiagnostics.msg"
  DEPENDENCIES std_msgs
)

# The rosidl_generator_py targets exported by the PyPI wheels carry the Python and numpy include directories
# of the machine the wheels were built on (/opt/python/cp311-cp311/...). CMake refuses to generate with an
# imported target that names a missing directory, so replace missing entries with this machine's directories.
# On a regular ROS install every entry exists and nothing changes.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)
get_directory_property(_stsr_imported_targets IMPORTED_TARGETS)
foreach(_target IN LISTS _stsr_imported_targets)
  if(NOT _target MATCHES "__rosidl_generator_py$")
    continue()
  endif()
  get_target_property(_includes ${_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(NOT _includes)
    continue()
  endif()
  set(_kept "")
  set(_missing FALSE)
  foreach(_dir IN LISTS _includes)
    if(EXISTS "${_dir}")
      list(APPEND _kept "${_dir}")
    else()
      set(_missing TRUE)
    endif()
  endforeach()
  if(_missing)
    list(APPEND _kept ${Python3_INCLUDE_DIRS} ${Python3_NumPy_INCLUDE_DIRS})
    list(REMOVE_DUPLICATES _kept)
    set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_kept}")
  endif()
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
