// Rig checks that resolve names (rig_checks.hpp).
#include "rig_checks.hpp"

#include <arpa/inet.h>
#include <netdb.h>
#include <netinet/in.h>
#include <sys/socket.h>

#include <cstring>
#include <filesystem>
#include <map>
#include <set>
#include <stdexcept>
#include <vector>

namespace gonio::goniod {
namespace {

namespace gp = gonio::protocol;

// Where an axis's controller is, as far as this machine can tell.
struct Controller {
  std::set<std::string> addresses;  // TCP: numeric addresses; RTU: the one canonical device path
  int port = 0;                     // TCP only
  std::string shown;                // what the clash message says it resolved to
};

std::string numeric(const sockaddr* address) {
  char text[INET6_ADDRSTRLEN] = {};
  if (address->sa_family == AF_INET) {
    const auto* v4 = reinterpret_cast<const sockaddr_in*>(address);
    inet_ntop(AF_INET, &v4->sin_addr, text, sizeof text);
  } else if (address->sa_family == AF_INET6) {
    const auto* v6 = reinterpret_cast<const sockaddr_in6*>(address);
    if (IN6_IS_ADDR_V4MAPPED(&v6->sin6_addr)) {
      // ::ffff:a.b.c.d is the IPv4 host a.b.c.d: compare it as such.
      in_addr v4{};
      std::memcpy(&v4, v6->sin6_addr.s6_addr + 12, sizeof v4);
      inet_ntop(AF_INET, &v4, text, sizeof text);
    } else {
      inet_ntop(AF_INET6, &v6->sin6_addr, text, sizeof text);
    }
  }
  return text;
}

// Every address `host` resolves to; empty when it does not resolve.
std::set<std::string> resolve(const std::string& host) {
  addrinfo hints{};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_STREAM;  // one entry per address, not one per socket type
  addrinfo* found = nullptr;
  std::set<std::string> addresses;
  if (getaddrinfo(host.c_str(), nullptr, &hints, &found) != 0) return addresses;
  for (const addrinfo* entry = found; entry; entry = entry->ai_next) {
    const std::string text = numeric(entry->ai_addr);
    if (!text.empty()) addresses.insert(text);
  }
  freeaddrinfo(found);
  return addresses;
}

std::string joined(const std::set<std::string>& words) {
  std::string out;
  for (const auto& word : words) out += (out.empty() ? "" : ", ") + word;
  return out;
}

Controller tcp_controller(const std::string& endpoint, std::map<std::string, std::set<std::string>>& cache) {
  Controller controller;
  // The host without case, brackets or trailing dots, the port as a number (parse_rig's rule).
  const gp::HostPort at = gp::split_host_port(gp::normalised_endpoint(gp::AxisDriver::modbus_tcp, endpoint));
  controller.port = at.port;
  auto [it, fresh] = cache.try_emplace(at.host);
  if (fresh) it->second = resolve(at.host);
  controller.addresses = it->second;
  if (controller.addresses.empty()) controller.addresses.insert(at.host);  // unresolved: its name
  return controller;
}

Controller rtu_controller(const std::string& path) {
  Controller controller;
  std::error_code error;
  std::filesystem::path canonical = std::filesystem::weakly_canonical(path, error);
  if (error) canonical = std::filesystem::path(path).lexically_normal();
  controller.addresses.insert(canonical.string());
  controller.shown = canonical.string();
  return controller;
}

}  // namespace

std::string check_distinct_controllers(const protocol::Rig& rig) {
  std::map<std::string, std::set<std::string>> resolved;  // host -> addresses, one lookup each
  std::vector<Controller> controllers;
  for (const gp::AxisConfig& axis : rig.axes) {
    try {
      controllers.push_back(axis.driver == gp::AxisDriver::modbus_tcp ? tcp_controller(axis.endpoint, resolved)
                                                                     : rtu_controller(axis.endpoint));
    } catch (const std::invalid_argument&) {
      controllers.push_back({{axis.endpoint}, 0, axis.endpoint});  // parse_rig refuses these first
    }
  }
  std::string problems;
  const std::string file = rig.source_name.empty() ? "rig file" : rig.source_name;
  for (std::size_t j = 1; j < rig.axes.size(); ++j) {
    for (std::size_t i = 0; i < j; ++i) {
      const gp::AxisConfig& a = rig.axes[i];
      const gp::AxisConfig& b = rig.axes[j];
      if (a.driver != b.driver || a.unit != b.unit || controllers[i].port != controllers[j].port) continue;
      std::set<std::string> common;
      for (const auto& address : controllers[i].addresses)
        if (controllers[j].addresses.count(address)) common.insert(address);
      if (common.empty()) continue;
      const bool tcp = a.driver == gp::AxisDriver::modbus_tcp;
      const std::string what =
          tcp ? "reach the same controller (address " + joined(common) + ", port " + std::to_string(controllers[i].port) + ")"
              : "are the same device (" + controllers[i].shown + ")";
      if (!problems.empty()) problems += "\n";
      problems += file + ": axes '" + a.name + "' and '" + b.name + "' are both unit " + std::to_string(a.unit) +
                  " on one " + (tcp ? "controller" : "serial line") + ": endpoints \"" + a.endpoint + "\" and \"" +
                  b.endpoint + "\" " + what +
                  ", so one axis's moves would go to the other's motor (give each axis on one controller its own "
                  "unit id, or correct the endpoint of the axis that is wired to another controller)";
    }
  }
  return problems;
}

}  // namespace gonio::goniod
