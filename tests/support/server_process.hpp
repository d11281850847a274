#pragma once
// apbr-server as a child process, for the suites where a fault or a tool must not share the
// test's own process: started on port 0, its "listening on" line read from stdout (at most
// kStartSeconds), its log (stderr) written to a file, stopped with SIGTERM (killed after
// kStopSeconds). Everything is inline: several test files include it.
#include <chrono>
#include <csignal>
#include <fcntl.h>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <poll.h>
#include <stdexcept>
#include <string>
#include <sys/wait.h>
#include <thread>
#include <unistd.h>
#include <vector>

namespace apbr::test {

class ServerProcess {
public:
  static constexpr int kStartSeconds = 60;
  static constexpr int kStopSeconds = 60;

  ServerProcess(const std::string& program, const std::vector<std::string>& args, std::filesystem::path log)
      : log_(std::move(log)) {
    int out[2];
    if (pipe(out) != 0) throw std::runtime_error("pipe failed");
    pid_ = fork();
    if (pid_ < 0) throw std::runtime_error("fork failed");
    if (pid_ == 0) {
      dup2(out[1], STDOUT_FILENO);
      const int err = ::open(log_.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
      if (err >= 0) dup2(err, STDERR_FILENO);
      close(out[0]);
      std::vector<std::string> copy = args;
      std::string path = program;
      std::vector<char*> argv{path.data()};
      for (auto& a : copy) argv.push_back(a.data());
      argv.push_back(nullptr);
      execv(path.c_str(), argv.data());
      _exit(127);
    }
    close(out[1]);
    std::string line;
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(kStartSeconds);
    while (line.find('\n') == std::string::npos && std::chrono::steady_clock::now() < deadline) {
      pollfd p{out[0], POLLIN, 0};
      if (poll(&p, 1, 200) <= 0) continue;
      char c[256];
      const auto n = read(out[0], c, sizeof c);
      if (n <= 0) break;
      line.append(c, std::size_t(n));
    }
    close(out[0]);
    const auto colon = line.rfind(':');
    if (line.rfind("listening on http://", 0) != 0 || colon == std::string::npos) {
      stop();
      throw std::runtime_error("apbr-server did not start: '" + line + "' (log: " + log_.string() + ")");
    }
    port_ = static_cast<unsigned short>(std::stoi(line.substr(colon + 1)));
  }
  ~ServerProcess() { stop(); }
  ServerProcess(const ServerProcess&) = delete;
  ServerProcess& operator=(const ServerProcess&) = delete;

  unsigned short port() const { return port_; }
  std::string url() const { return "ws://127.0.0.1:" + std::to_string(port_) + "/ws"; }

  /// True while the process has not exited (a crash shows here).
  bool running() {
    if (pid_ <= 0) return false;
    int status = 0;
    if (waitpid(pid_, &status, WNOHANG) == 0) return true;
    exitStatus_ = status;
    pid_ = -1;
    return false;
  }
  std::string log() const {
    std::ifstream in(log_);
    return std::string(std::istreambuf_iterator<char>(in), {});
  }
  const std::filesystem::path& logPath() const { return log_; }

  /// SIGTERM, then the exit status (waitpid's); a server that does not stop within
  /// kStopSeconds is killed and reported as such.
  int stop() {
    if (pid_ > 0) {
      kill(pid_, SIGTERM);
      const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(kStopSeconds);
      int status = 0;
      while (waitpid(pid_, &status, WNOHANG) == 0) {
        if (std::chrono::steady_clock::now() > deadline) {
          kill(pid_, SIGKILL);
          waitpid(pid_, &status, 0);
          break;
        }
        std::this_thread::sleep_for(std::chrono::milliseconds(20));
      }
      exitStatus_ = status;
      pid_ = -1;
    }
    return exitStatus_;
  }

private:
  std::filesystem::path log_;
  pid_t pid_ = -1;
  unsigned short port_ = 0;
  int exitStatus_ = -1;
};

} // namespace apbr::test
