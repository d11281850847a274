#pragma once
// What a session controller needs of its connection: writes, its strand, its timers. The
// WebSocket session implements it over Beast; the controller's unit tests with a fake.
#include "apbr/protocol/errors.hpp"

#include <cstdint>
#include <functional>
#include <string>

namespace apbr::server {

/// The controller's timers; the idle timeout is the transport's own.
enum class SessionTimer : std::uint8_t { Playback, Script };

class SessionTransport {
public:
  using Task = std::function<void()>;
  /// Runs a task on the session's strand; callable from any thread, also after the session has
  /// gone (then the task is dropped).
  using Post = std::function<void(Task)>;

  virtual ~SessionTransport() = default;

  /// Queues one message (text: JSON; binary: a frame) behind the write in flight.
  virtual void send(bool binary, std::string bytes) = 0;
  /// After a fatal error `why`: nothing more is read, the queue is written, then the connection
  /// closes with protocol::closeCodeOf(why) and the code's wire name as the reason.
  virtual void closeAfterWrites(protocol::ErrorCode why) = 0;
  /// Closing or closed: nothing more is rendered or sent.
  virtual bool closing() const = 0;
  /// Call on the strand; the function it returns may be called from any thread.
  virtual Post post() = 0;
  /// Calls `fire` on the strand after `seconds` unless cancelled, restarted or closing first.
  virtual void startTimer(SessionTimer timer, double seconds, Task fire) = 0;
  virtual void cancelTimer(SessionTimer timer) = 0;
};

} // namespace apbr::server
