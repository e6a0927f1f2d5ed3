// deploy/install.sh run into a staging root (DESTDIR), and goniod's systemd notifications read
// from a real notify socket: READY=1 once the API is bound, WATCHDOG=1 pings, STOPPING=1 on SIGTERM.
#include <gtest/gtest.h>
#include <fcntl.h>
#include <poll.h>
#include <spawn.h>
#include <sys/wait.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "run_command.hpp"

namespace fs = std::filesystem;

extern char** environ;

namespace {

std::string read_text(const fs::path& path) {
  std::ifstream in(path);
  std::stringstream text;
  text << in.rdbuf();
  return text.str();
}

class TempDir {
 public:
  TempDir() {
    std::string pattern = (fs::temp_directory_path() / "gonio-deploy-XXXXXX").string();
    if (::mkdtemp(pattern.data()) == nullptr) throw std::runtime_error("mkdtemp failed");
    path_ = pattern;
  }
  ~TempDir() {
    std::error_code ignored;
    fs::remove_all(path_, ignored);
  }
  const fs::path& path() const { return path_; }

 private:
  fs::path path_;
};

gonio::test::CommandResult run_install(const fs::path& root, const std::string& prefix) {
  return gonio::test::run_command({"/bin/sh", GONIO_SOURCE_DIR "/deploy/install.sh", "--build-dir", GONIO_BUILD_DIR,
                                   "--destdir", root.string(), "--prefix", prefix});
}

}  // namespace

TEST(Install, StagingRootGetsBinariesUnitAndOwnerOnlyToken) {
  TempDir root;
  const auto first = run_install(root.path(), "/opt/gonio");
  ASSERT_EQ(first.exit_code, 0) << first.out << first.err;

  const fs::path token = root.path() / "etc/gonio/goniod.token";
  struct stat st {};
  ASSERT_EQ(::stat(token.c_str(), &st), 0) << "no token file at " << token;
  EXPECT_EQ(st.st_mode & 07777, 0600u) << "token mode is " << std::oct << (st.st_mode & 07777);
  EXPECT_EQ(st.st_uid, ::geteuid()) << "without a gonio user the token stays with the installing user";
  std::string token_text = read_text(token);
  while (!token_text.empty() && token_text.back() == '\n') token_text.pop_back();
  EXPECT_GE(token_text.size(), 16u) << "goniod refuses tokens shorter than 16 characters";
  EXPECT_EQ(token_text.find_first_not_of("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789"),
            std::string::npos);

  struct stat etc {};
  ASSERT_EQ(::stat((root.path() / "etc/gonio").c_str(), &etc), 0);
  EXPECT_EQ(etc.st_mode & 07, 0u) << "/etc/gonio must not be readable by others";
  EXPECT_TRUE(fs::is_directory(root.path() / "var/lib/gonio"));
  EXPECT_TRUE(fs::exists(root.path() / "etc/gonio/rig.toml"));
  EXPECT_TRUE(fs::exists(root.path() / "opt/gonio/bin/goniod"));
  EXPECT_TRUE(fs::exists(root.path() / "opt/gonio/bin/gonioctl"));

  const std::string unit = read_text(root.path() / "etc/systemd/system/goniod.service");
  ASSERT_FALSE(unit.empty()) << "no unit file installed";
  EXPECT_NE(unit.find("\nType=notify\n"), std::string::npos);
  EXPECT_NE(unit.find("\nWatchdogSec="), std::string::npos);
  EXPECT_NE(unit.find("\nUser=gonio\n"), std::string::npos);
  EXPECT_NE(unit.find("\nProtectSystem=strict\n"), std::string::npos);
  EXPECT_NE(unit.find("ReadWritePaths=/var/lib/gonio"), std::string::npos);
  EXPECT_NE(unit.find("ExecStart=/opt/gonio/bin/goniod --rig /etc/gonio/rig.toml --db /var/lib/gonio/gonio.db"),
            std::string::npos);
  EXPECT_EQ(unit.find('@'), std::string::npos) << "a placeholder was left in the unit";

  // A second run keeps the token and the operator's rig file, and repairs a loosened mode.
  std::ofstream(root.path() / "etc/gonio/rig.toml", std::ios::app) << "# edited by the operator\n";
  ASSERT_EQ(::chmod(token.c_str(), 0644), 0);
  const auto second = run_install(root.path(), "/opt/gonio");
  ASSERT_EQ(second.exit_code, 0) << second.out << second.err;
  std::string again = read_text(token);
  while (!again.empty() && again.back() == '\n') again.pop_back();
  EXPECT_EQ(again, token_text);
  ASSERT_EQ(::stat(token.c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 07777, 0600u);
  EXPECT_NE(read_text(root.path() / "etc/gonio/rig.toml").find("# edited by the operator"), std::string::npos);
}

TEST(Install, RefusesARelativePrefix) {
  TempDir root;
  const auto result = run_install(root.path(), "usr/local");
  EXPECT_EQ(result.exit_code, 2);
  EXPECT_NE(result.err.find("--prefix must be an absolute path"), std::string::npos) << result.err;
  EXPECT_FALSE(fs::exists(root.path() / "etc/gonio/goniod.token"));
}

#if GONIO_HAVE_SYSTEMD
namespace {

// goniod as a child with the test's environment and stdout on a pipe; stopped by its pid.
class Daemon {
 public:
  explicit Daemon(const std::vector<std::string>& argv) {
    int fds[2];
    if (::pipe2(fds, O_CLOEXEC) != 0) throw std::runtime_error("pipe failed");
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_adddup2(&actions, fds[1], STDOUT_FILENO);
    std::vector<char*> args;
    for (const std::string& a : argv) args.push_back(const_cast<char*>(a.c_str()));
    args.push_back(nullptr);
    const int rc = ::posix_spawn(&pid_, args[0], &actions, nullptr, args.data(), environ);
    posix_spawn_file_actions_destroy(&actions);
    ::close(fds[1]);
    stdout_fd_ = fds[0];
    if (rc != 0) {
      pid_ = -1;
      throw std::runtime_error("cannot start " + argv[0]);
    }
  }
  ~Daemon() {
    if (pid_ > 0) {
      ::kill(pid_, SIGKILL);
      wait();
    }
    ::close(stdout_fd_);
  }
  Daemon(const Daemon&) = delete;
  Daemon& operator=(const Daemon&) = delete;

  // The first whole stdout line, or "" at EOF or after timeout_ms.
  std::string first_line(int timeout_ms) {
    std::string line;
    char c = 0;
    for (;;) {
      pollfd p{stdout_fd_, POLLIN, 0};
      if (::poll(&p, 1, timeout_ms) <= 0 || ::read(stdout_fd_, &c, 1) != 1) return "";
      if (c == '\n') return line;
      line += c;
    }
  }
  int wait() {
    int status = 0;
    if (pid_ > 0 && ::waitpid(pid_, &status, 0) == pid_) pid_ = -1;
    return status;
  }
  pid_t pid() const { return pid_; }

 private:
  pid_t pid_ = -1;
  int stdout_fd_ = -1;
};

// A datagram socket standing in for systemd's notify socket.
class NotifySocket {
 public:
  explicit NotifySocket(const fs::path& path) : path_(path) {
    fd_ = ::socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    if (fd_ < 0) throw std::runtime_error("socket failed");
    sockaddr_un address{};
    address.sun_family = AF_UNIX;
    const std::string p = path.string();
    if (p.size() >= sizeof(address.sun_path)) throw std::runtime_error("socket path too long: " + p);
    p.copy(address.sun_path, p.size());
    if (::bind(fd_, reinterpret_cast<const sockaddr*>(&address), sizeof(address)) != 0)
      throw std::runtime_error("bind " + p + " failed");
  }
  ~NotifySocket() { ::close(fd_); }
  NotifySocket(const NotifySocket&) = delete;
  NotifySocket& operator=(const NotifySocket&) = delete;

  // The next datagram containing `field` (one of its newline-separated assignments), or "".
  std::string wait_for(const std::string& field, int timeout_ms) {
    for (;;) {
      pollfd p{fd_, POLLIN, 0};
      if (::poll(&p, 1, timeout_ms) <= 0) return "";
      char buffer[4096];
      const ssize_t n = ::recv(fd_, buffer, sizeof(buffer), 0);
      if (n <= 0) return "";
      const std::string message(buffer, static_cast<size_t>(n));
      received_ += message + "|";
      if (("\n" + message + "\n").find("\n" + field + "\n") != std::string::npos) return message;
    }
  }
  const std::string& received() const { return received_; }

 private:
  fs::path path_;
  int fd_ = -1;
  std::string received_;
};

}  // namespace

TEST(Systemd, GoniodNotifiesReadyWatchdogAndStopping) {
  TempDir dir;
  NotifySocket notify(dir.path() / "notify.sock");
  {
    std::ofstream token(dir.path() / "goniod.token");
    token << "test-token-0123456789abcdef\n";
  }
  ASSERT_EQ(::chmod((dir.path() / "goniod.token").c_str(), 0600), 0);

  // goniod connects to the devices when a run starts, so the example rig serves for start-up.
  ::setenv("NOTIFY_SOCKET", (dir.path() / "notify.sock").c_str(), 1);
  ::setenv("WATCHDOG_USEC", "200000", 1);  // pings expected every 100 ms
  Daemon goniod({GONIOD_BIN, "--rig", GONIO_SOURCE_DIR "/rigs/single-interface.toml", "--db",
                                    (dir.path() / "gonio.db").string(), "--listen", "127.0.0.1:0", "--token-file",
                                    (dir.path() / "goniod.token").string()});
  ::unsetenv("NOTIFY_SOCKET");
  ::unsetenv("WATCHDOG_USEC");

  const std::string line = goniod.first_line(10000);
  ASSERT_NE(line.find("\"ready\":true"), std::string::npos) << "goniod printed no ready line: " << line;
  const std::string ready = notify.wait_for("READY=1", 5000);
  ASSERT_FALSE(ready.empty()) << "no READY=1 datagram; received: " << notify.received();
  EXPECT_FALSE(notify.wait_for("WATCHDOG=1", 5000).empty()) << "no watchdog ping; received: " << notify.received();
  EXPECT_FALSE(notify.wait_for("WATCHDOG=1", 5000).empty()) << "only one watchdog ping; received: " << notify.received();

  ASSERT_EQ(::kill(goniod.pid(), SIGTERM), 0);
  EXPECT_FALSE(notify.wait_for("STOPPING=1", 5000).empty()) << "no STOPPING=1; received: " << notify.received();
  const int status = goniod.wait();
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << "goniod status " << status;
}
#endif
