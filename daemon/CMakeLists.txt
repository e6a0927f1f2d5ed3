# goniod and gonioctl over shared pieces (store, config glue). The only place parts are wired.
foreach(part common goniod gonioctl)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${part}/CMakeLists.txt)
    add_subdirectory(${part})
  endif()
endforeach()
