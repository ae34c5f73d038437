# Work around a quirk of the ROS 2 Jazzy PyPI wheels (a no-op on a regular ROS 2 install).
#
# The wheels' exported `<pkg>::<pkg>__rosidl_generator_py` targets name the include directories
# of the machine that built the wheels (/opt/python/cp311-cp311/...), which do not exist here, so
# CMake refuses to generate. At the end of configure, every imported target that names such a
# non-existent Python or NumPy include directory gets the local ones instead. When no target names
# a missing directory (any apt or source install of ROS 2), nothing is changed.

function(_prs3_msgs_local_python_includes out_var)
  if(DEFINED Python3_EXECUTABLE)
    set(_python "${Python3_EXECUTABLE}")
  else()
    find_package(Python3 REQUIRED COMPONENTS Interpreter)
    set(_python "${Python3_EXECUTABLE}")
  endif()
  execute_process(
    COMMAND "${_python}" -c
      "import sysconfig, numpy; print(sysconfig.get_paths()['include'] + ';' + numpy.get_include())"
    OUTPUT_VARIABLE _dirs
    OUTPUT_STRIP_TRAILING_WHITESPACE
    RESULT_VARIABLE _rc)
  if(NOT _rc EQUAL 0)
    message(FATAL_ERROR "Could not ask ${_python} for its Python and NumPy include directories")
  endif()
  set(${out_var} "${_dirs}" PARENT_SCOPE)
endfunction()

function(_prs3_msgs_fix_wheel_include_dirs)
  get_directory_property(_targets DIRECTORY "${CMAKE_SOURCE_DIR}" IMPORTED_TARGETS)
  set(_local_dirs "")
  set(_fixed 0)
  foreach(_target IN LISTS _targets)
    get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT _dirs)
      continue()
    endif()
    set(_missing_python_dir FALSE)
    foreach(_dir IN LISTS _dirs)
      if(_dir MATCHES "/include/python3|/numpy/_?core/include" AND NOT EXISTS "${_dir}")
        set(_missing_python_dir TRUE)
      endif()
    endforeach()
    if(NOT _missing_python_dir)
      continue()
    endif()
    if(NOT _local_dirs)
      _prs3_msgs_local_python_includes(_local_dirs)
    endif()
    set(_new_dirs "")
    foreach(_dir IN LISTS _dirs)
      if(_dir MATCHES "/include/python3|/numpy/_?core/include" AND NOT EXISTS "${_dir}")
        continue()
      endif()
      list(APPEND _new_dirs "${_dir}")
    endforeach()
    list(APPEND _new_dirs ${_local_dirs})
    list(REMOVE_DUPLICATES _new_dirs)
    set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_new_dirs}")
    math(EXPR _fixed "${_fixed} + 1")
  endforeach()
  if(_fixed GREATER 0)
    message(STATUS "PyPI wheel quirk: replaced missing Python/NumPy include dirs in "
      "${_fixed} imported targets with: ${_local_dirs}")
  endif()
endfunction()

cmake_language(DEFER DIRECTORY "${CMAKE_SOURCE_DIR}" CALL _prs3_msgs_fix_wheel_include_dirs)
