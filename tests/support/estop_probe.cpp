#include "estop_probe.hpp"

#include "gonio/protocol/rig.hpp"

#include <arpa/inet.h>
#include <httplib.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <chrono>
#include <stdexcept>

namespace gonio::test {

using Clock = std::chrono::steady_clock;

namespace {

int connect_loopback(int port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (fd < 0) throw std::runtime_error("socket failed");
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(static_cast<std::uint16_t>(port));
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0) {
    ::close(fd);
    throw std::runtime_error("cannot connect to goniod on port " + std::to_string(port));
  }
  return fd;
}

// The status code of the reply's first line, read byte by byte (the stream's body follows).
int read_status(int fd) {
  std::string line;
  char c = 0;
  pollfd p{fd, POLLIN, 0};
  while (line.size() < 200) {
    if (::poll(&p, 1, 10000) <= 0) return 0;
    if (::recv(fd, &c, 1, 0) != 1) return 0;
    if (c == '\n') break;
    line += c;
  }
  // "HTTP/1.1 200 OK"
  const auto space = line.find(' ');
  return space == std::string::npos ? 0 : std::atoi(line.c_str() + space + 1);
}

}  // namespace

LiveStreams::LiveStreams(int port, int count) {
  for (int k = 0; k < count; ++k) {
    const int fd = connect_loopback(port);
    const std::string request = "GET /v1/events HTTP/1.1\r\nHost: 127.0.0.1\r\nAccept: text/event-stream\r\n\r\n";
    if (::send(fd, request.data(), request.size(), MSG_NOSIGNAL) != static_cast<ssize_t>(request.size())) {
      ::close(fd);
      throw std::runtime_error("cannot send a stream request");
    }
    statuses_.push_back(read_status(fd));
    fds_.push_back(fd);
  }
  reader_ = std::thread([this] {
    std::vector<pollfd> p;
    for (int fd : fds_) p.push_back(pollfd{fd, POLLIN, 0});
    char buffer[4096];
    while (!stop_) {
      if (::poll(p.data(), p.size(), 50) <= 0) continue;
      for (auto& one : p) {
        if (!(one.revents & (POLLIN | POLLHUP | POLLERR))) continue;
        const ssize_t n = ::recv(one.fd, buffer, sizeof buffer, MSG_DONTWAIT);
        if (n > 0) bytes_ += static_cast<std::uint64_t>(n);
        else if (n == 0) one.events = 0;  // closed by the server: stop watching it
      }
    }
  });
}

LiveStreams::~LiveStreams() {
  stop_ = true;
  if (reader_.joinable()) reader_.join();
  for (int fd : fds_) ::close(fd);
}

int LiveStreams::open_streams() const {
  int n = 0;
  for (std::size_t k = 0; k < fds_.size(); ++k) {
    if (statuses_[k] != 200) continue;
    pollfd p{fds_[k], POLLRDHUP, 0};
    if (::poll(&p, 1, 0) == 0 || !(p.revents & (POLLRDHUP | POLLHUP | POLLERR))) ++n;
  }
  return n;
}

double EstopAudit::latency_wall() const { return (last_stop_rig - request_rig) / time_scale; }

EstopAudit estop_and_audit(SimulatedRig& rig, const std::string& body, const std::string& content_type,
                           double wait_s) {
  EstopAudit out;
  out.time_scale = rig.sim_ready().at("time_scale").get<double>();
  const protocol::Rig config = protocol::load_rig(rig.rig_file());
  const std::size_t before = read_command_log(rig.command_log()).size();

  const std::string url = rig.url();
  const auto colon = url.rfind(':');
  httplib::Client client("127.0.0.1", std::atoi(url.c_str() + colon + 1));
  client.set_read_timeout(30, 0);
  httplib::Headers headers{{"Authorization", "Bearer " + rig.token()}};
  out.request_rig = rig.sim_rig_time();
  const auto sent = Clock::now();
  auto result = body.empty() ? client.Post("/v1/estop", headers)
                             : client.Post("/v1/estop", headers, body, content_type.c_str());
  out.reply_wall = std::chrono::duration<double>(Clock::now() - sent).count();
  if (result) {
    out.status = result->status;
    out.reply = nlohmann::json::parse(result->body, nullptr, false);
  }

  const auto deadline = Clock::now() + std::chrono::duration<double>(wait_s);
  std::vector<CommandLogRow> rows;
  while (true) {
    rows = read_command_log(rig.command_log());
    out.stop_rig.clear();
    for (std::size_t k = before; k < rows.size(); ++k)
      if (rows[k].kind == "estop" && !out.stop_rig.count(rows[k].axis)) out.stop_rig[rows[k].axis] = rows[k].rig_time;
    out.every_axis = out.stop_rig.size() == config.axes.size();
    if (out.every_axis || Clock::now() > deadline) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(5));  // polling the log file
  }
  bool stopped = false;
  for (std::size_t k = before; k < rows.size(); ++k) {
    if (rows[k].kind == "estop") stopped = true;
    else if (stopped && (rows[k].kind == "move" || rows[k].kind == "home")) ++out.commands_after;
  }
  for (const auto& [axis, t] : out.stop_rig) out.last_stop_rig = std::max(out.last_stop_rig, t);
  return out;
}

std::string two_link_rig(const std::string& dir) {
  std::string text = read_text_file(std::string(GONIO_SOURCE_DIR) + "/rigs/single-interface.toml");
  const auto second = text.find("endpoint", text.find("name = \"detector\""));
  const auto quote = text.find('"', second);
  text.replace(quote + 1, text.find('"', quote + 1) - quote - 1, "127.0.0.2:0");
  const std::string path = dir + "/two-links.toml";
  write_text_file(path, text);
  return path;
}

}  // namespace gonio::test
