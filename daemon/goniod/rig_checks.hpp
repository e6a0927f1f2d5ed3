// Checks of the rig file that need the network or the file system, run at goniod's start before
// anything connects. parse_rig has already compared what the text alone can tell
// (protocol::normalised_endpoint); these resolve what it cannot.
#pragma once

#include <string>

#include "gonio/protocol/rig.hpp"

namespace gonio::goniod {

// Two axes on one controller with one unit id, however their endpoints are spelled. Modbus TCP:
// host names resolved (getaddrinfo); two endpoints are one controller when their ports are equal
// and their address sets intersect (IPv4-mapped IPv6 counts as IPv4). A name that does not
// resolve is compared as written (normalised). Modbus RTU: device paths compared after resolving
// links (std::filesystem::weakly_canonical, so a path that does not exist yet compares too).
// Empty when every axis has its own controller and unit; otherwise one line per clash, naming
// both axes, both spellings and what to change.
std::string check_distinct_controllers(const protocol::Rig& rig);

}  // namespace gonio::goniod
