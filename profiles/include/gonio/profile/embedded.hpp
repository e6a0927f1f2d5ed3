// The profile files compiled into the programs (profiles/CMakeLists.txt embeds the text of every
// profiles/*.toml at build time). protocol/ looks built-in profiles up here by name
// (profile_file.hpp builtin_profile); nothing else reads these texts.
#pragma once

#include <span>

namespace gonio::profile {

struct EmbeddedProfile {
  const char* file;  // "applied-motion.toml"
  const char* text;  // the whole file
};

std::span<const EmbeddedProfile> embedded_profiles();

}  // namespace gonio::profile
