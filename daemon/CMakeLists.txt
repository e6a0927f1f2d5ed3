# goniod and gonioctl over the shared targets planner, store and files. The only place parts are
# wired together.
foreach(part planner store files goniod gonioctl)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${part}/CMakeLists.txt)
    add_subdirectory(${part})
  endif()
endforeach()
