# Device profiles as data (profiles/*.toml, docs/adding-a-device.md).
# gonio_profile: the plain struct and each family's typed view of it (header only, standard library
# only), shared by protocol/ (which reads the files), drivers/ and simulators/; the drivers link no
# gonio part for it. gonio_profile_texts: the text of every profile file, embedded at build time,
# for protocol/'s lookup of the built-in profiles by name.
add_library(gonio_profile INTERFACE)
target_include_directories(gonio_profile INTERFACE include)

file(GLOB GONIO_PROFILE_FILES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.toml)
set(GONIO_EMBEDDED_PROFILES ${CMAKE_CURRENT_BINARY_DIR}/embedded_profiles.cpp)
add_custom_command(OUTPUT ${GONIO_EMBEDDED_PROFILES}
  COMMAND ${CMAKE_COMMAND} -DSOURCE_DIR=${CMAKE_CURRENT_SOURCE_DIR} -DOUTPUT=${GONIO_EMBEDDED_PROFILES}
          -P ${CMAKE_CURRENT_SOURCE_DIR}/embed.cmake
  DEPENDS ${GONIO_PROFILE_FILES} ${CMAKE_CURRENT_SOURCE_DIR}/embed.cmake
  COMMENT "Embedding profiles/*.toml"
  VERBATIM)
add_library(gonio_profile_texts STATIC ${GONIO_EMBEDDED_PROFILES})
target_link_libraries(gonio_profile_texts PUBLIC gonio_profile)
