#include "websocket_session.hpp"

#include "message_rate.hpp"
#include "session_controller.hpp"

#include <chrono>
#include <deque>

namespace apbr::server {

namespace {

// Written bounds (STYLE.md habit 8). A session stops reading while this many messages wait to
// be written (back-pressure on a client that sends faster than it reads); one message causes
// at most 2 replies.
constexpr std::size_t kReadPauseQueueLength = 16;
// The queue's bound: the read pause, plus the frames flow control allows (max_unacked_frames is
// at most 64) with a stats message each. A client this far behind is disconnected.
constexpr std::size_t kMaxQueuedMessages = kReadPauseQueueLength + 2 + 2 * 64;

net::steady_timer::duration durationOf(double seconds) {
  return std::chrono::duration_cast<net::steady_timer::duration>(std::chrono::duration<double>(seconds));
}

class WebSocketSession final : public std::enable_shared_from_this<WebSocketSession>, public SessionTransport {
public:
  WebSocketSession(WebSocketStream&& ws, std::shared_ptr<SharedState> state, std::string address)
      : ws_(std::move(ws)), state_(std::move(state)), idle_(ws_.get_executor()), playTimer_(ws_.get_executor()),
        scriptTimer_(ws_.get_executor()), address_(std::move(address)) {
    controller_.emplace(*state_, *this, state_->nextSessionId(), address_);
  }

  ~WebSocketSession() override {
    controller_.reset(); // the budget goes back first, then the address's count
    if (!address_.empty()) state_->addresses().release(address_);
  }

  void run(http::request<http::string_body> request, std::optional<AccessRefusal> refused) {
    refused_ = std::move(refused);
    // Beast's suggested server timeouts (30 s handshake, pings on an idle connection so that a
    // dead peer is found); the session's own idle timeout is the timer below.
    ws_.visit([&](auto& ws) {
      ws.set_option(websocket::stream_base::timeout::suggested(beast::role_type::server));
      ws.set_option(websocket::stream_base::decorator(
          [](websocket::response_type& res) { res.set(http::field::server, "apbr-server " APBR_VERSION); }));
      // No limit in Beast, which would close with 1009 before the session could answer: the
      // session reads at most max_message_bytes + 1 of a message and refuses it itself (onRead).
      ws.read_message_max(0);
      ws.async_accept(request, beast::bind_front_handler(&WebSocketSession::onAccept, shared_from_this()));
    });
  }

  // ----- SessionTransport

  void send(bool binary, std::string bytes) override {
    if (closing_ && !closeAfterWrite_) return;
    if (queue_.size() >= kMaxQueuedMessages) {
      spdlog::warn("session {}: {} messages queued, the client does not read: closing", controller_->id(),
                   queue_.size());
      closing_ = true;
      ws_.closeSocket();
      return;
    }
    queue_.push_back({binary, std::move(bytes)});
    if (queue_.size() == 1) doWrite();
  }

  void closeAfterWrites(protocol::ErrorCode why) override {
    const auto reason = protocol::wireName(why);
    closeReason_ = websocket::close_reason(static_cast<websocket::close_code>(protocol::closeCodeOf(why)),
                                           beast::string_view(reason.data(), reason.size()));
    closing_ = true;
    closeAfterWrite_ = true;
    stopTimers();
    if (queue_.empty()) { // nothing left to write first
      closeAfterWrite_ = false;
      closeWith(closeReason_);
    }
  }

  bool closing() const override { return closing_; }

  Post post() override {
    return [weak = weak_from_this(), executor = ws_.get_executor()](Task task) {
      net::post(executor, [weak, task = std::move(task)] {
        if (auto self = weak.lock()) guarded(self->controller_->id(), task);
      });
    };
  }

  void startTimer(SessionTimer timer, double seconds, Task fire) override {
    auto& t = timerOf(timer);
    t.expires_after(durationOf(seconds));
    t.async_wait([weak = weak_from_this(), fire = std::move(fire)](beast::error_code ec) {
      auto self = weak.lock();
      if (ec || !self || self->closing_) return;
      guarded(self->controller_->id(), fire);
    });
  }

  void cancelTimer(SessionTimer timer) override { timerOf(timer).cancel(); }

private:
  struct Outgoing {
    bool binary = false;
    std::string bytes;
  };

  net::steady_timer& timerOf(SessionTimer timer) { return timer == SessionTimer::Playback ? playTimer_ : scriptTimer_; }

  void onAccept(beast::error_code ec) {
    if (ec) return fail(ec, "websocket accept");
    if (refused_) {
      // The error, then close code 1008 with the reason, so that a browser (which sees neither
      // an HTTP status nor headers of a refused upgrade) can tell the user why.
      state_->metrics().refuse(refused_->reason);
      controller_->sendError(refused_->code, "connection: " + refused_->message, {});
      return;
    }
    armIdleTimer();
    doRead();
  }

  void doRead() {
    // At most one byte past the limit is kept: enough to know that a message is too large.
    const auto limit = static_cast<std::size_t>(state_->limits().maxMessageBytes) + 1 - buffer_.size();
    ws_.visit([&](auto& ws) {
      ws.async_read_some(buffer_, limit, beast::bind_front_handler(&WebSocketSession::onRead, shared_from_this()));
    });
  }

  void stopTimers() {
    idle_.cancel();
    playTimer_.cancel();
    scriptTimer_.cancel();
  }

  /// A part of a message has been read (the first part follows its first frame header).
  void onRead(beast::error_code ec, std::size_t) {
    if (ec) {
      stopTimers();
      return fail(ec, "websocket read");
    }
    if (closing_) return; // a fatal error is being written: nothing more is read
    const auto maxBytes = static_cast<std::uint64_t>(state_->limits().maxMessageBytes);
    if (!message_) {
      // Every message read has had its first header scanned; a missing one is a defect.
      message_ = ws_.takeMessageStart().value_or(MessageStart{true, 0});
      if (!message_->text) {
        // README 1: a client never sends binary frames.
        return refuse(protocol::ErrorCode::BadJson, "message: a binary frame; clients send JSON in text frames");
      }
      if (message_->firstFrameBytes > maxBytes) return refuseTooLarge(message_->firstFrameBytes);
    }
    if (buffer_.size() > maxBytes) return refuseTooLarge(std::nullopt); // frames that add up to too much
    if (!ws_.isMessageDone()) return doRead();
    message_.reset();
    std::string text = beast::buffers_to_string(buffer_.data());
    buffer_.consume(buffer_.size());
    if (admitMessage(text)) {
      guarded(controller_->id(), [&] { controller_->handle(text); }); // handle() replies to every error itself
      if (!closing_) armIdleTimer(); // after handle(): a hello changes which timeout applies
    }
    if (queue_.size() >= kReadPauseQueueLength) {
      readPaused_ = true; // onWrite resumes once the queue has drained below the mark
      return;
    }
    doRead();
  }

  /// README 8: at most max_messages_per_second in any one-second window, acks in their own
  /// (MessageRate); the excess is dropped with a rate_limited error, at most one such error a
  /// second.
  bool admitMessage(const std::string& text) {
    const auto now = std::chrono::steady_clock::now();
    const auto kind = MessageRate::kindOf(text, state_->limits());
    if (rate_.admit(kind, now)) return true;
    state_->metrics().refuse(Refusal::RateLimited); // every message dropped, not only those reported
    if (rate_.errorDue(now)) {
      const auto limit = std::to_string(state_->limits().maxMessagesPerSecond);
      controller_->sendError(protocol::ErrorCode::RateLimited,
                             kind == MessageRate::Kind::Ack ? "ack: over " + limit + " acks a second, dropped"
                                                            : "message: over " + limit + " messages a second, dropped",
                             {});
    }
    return false;
  }

  /// A fatal refusal of the message being read: the error, then the close of closeCodeOf(code);
  /// the rest of the message is never read.
  void refuse(protocol::ErrorCode code, const std::string& message) {
    buffer_.consume(buffer_.size());
    if (const auto refusal = refusalOf(code)) state_->metrics().refuse(*refusal);
    controller_->sendError(code, message, {}, true);
  }

  void refuseTooLarge(std::optional<std::uint64_t> announced) {
    const auto limit = std::to_string(state_->limits().maxMessageBytes);
    refuse(protocol::ErrorCode::TooLarge,
           announced ? "message: " + std::to_string(*announced) + " bytes is over the limit of " + limit
                     : "message: its frames add up to over the limit of " + limit + " bytes");
  }

  /// Before hello: hello_timeout_s, then closed. Once admitted: idle_timeout_s without a
  /// message, with a warning (idle_timeout, not fatal) idleWarningLeadSeconds() before the close.
  /// Each arm starts a new generation, so that a wait that had already fired when it was
  /// replaced does nothing.
  void armIdleTimer() {
    const auto& config = state_->config();
    if (!controller_->admitted() && helloTimerArmed_) return; // counted from the upgrade: no extension
    const auto generation = ++idleGeneration_;
    if (!controller_->admitted()) {
      helloTimerArmed_ = true;
      const double seconds = config.helloTimeoutSeconds;
      return waitIdle(seconds, generation, [seconds](WebSocketSession& self) {
        self.controller_->replyError(protocol::ErrorCode::IdleTimeout,
                                     "session: no hello within " + secondsText(seconds) + " of connecting", {});
      });
    }
    const double timeout = config.idleTimeoutSeconds;
    const double lead = config.idleWarningLeadSeconds();
    waitIdle(timeout - lead, generation, [timeout, lead, generation](WebSocketSession& self) {
      self.controller_->sendError(protocol::ErrorCode::IdleTimeout,
                                  "session: no message for " + secondsText(timeout - lead) + "; it closes in " +
                                      secondsText(lead) + " unless a message arrives",
                                  {}, false);
      self.waitIdle(lead, generation, [timeout](WebSocketSession& last) {
        last.controller_->replyError(protocol::ErrorCode::IdleTimeout,
                                     "session: no message for " + secondsText(timeout), {});
      });
    });
  }

  static std::string secondsText(double seconds) {
    std::string text = std::to_string(seconds);
    text.erase(text.find_last_not_of('0') + 1);
    if (text.back() == '.') text.pop_back();
    return text + " s";
  }

  template <typename Fire> void waitIdle(double seconds, std::uint64_t generation, Fire fire) {
    idle_.expires_after(durationOf(seconds));
    idle_.async_wait([weak = weak_from_this(), generation, fire = std::move(fire)](beast::error_code ec) {
      auto self = weak.lock();
      if (ec || !self || self->closing_ || self->idleGeneration_ != generation) return;
      guarded(self->controller_->id(), [&] { fire(*self); });
    });
  }

  void doWrite() {
    ws_.visit([&](auto& ws) {
      ws.binary(queue_.front().binary);
      ws.async_write(net::buffer(queue_.front().bytes),
                     beast::bind_front_handler(&WebSocketSession::onWrite, shared_from_this()));
    });
  }

  void onWrite(beast::error_code ec, std::size_t) {
    if (ec) return fail(ec, "websocket write");
    queue_.pop_front();
    if (readPaused_ && queue_.size() < kReadPauseQueueLength) {
      readPaused_ = false;
      doRead();
    }
    if (!queue_.empty()) return doWrite();
    if (closeAfterWrite_) {
      closeAfterWrite_ = false;
      closeWith(closeReason_);
    }
  }

  void closeWith(const websocket::close_reason& reason) {
    ws_.visit([&](auto& ws) {
      ws.async_close(reason, [self = shared_from_this()](beast::error_code e) {
        if (e) fail(e, "websocket close");
      });
    });
  }

  WebSocketStream ws_;
  beast::flat_buffer buffer_;
  std::shared_ptr<SharedState> state_;
  net::steady_timer idle_;
  net::steady_timer playTimer_;
  net::steady_timer scriptTimer_;
  std::deque<Outgoing> queue_; // at most kMaxQueuedMessages; front() is the write in flight
  bool closing_ = false;
  bool closeAfterWrite_ = false;
  websocket::close_reason closeReason_{websocket::close_code::normal}; // sent after a fatal error
  const std::string address_;            // counted in the AddressCounter while the session lives; empty: not
  std::optional<AccessRefusal> refused_; // set: the session only sends this and closes
  bool readPaused_ = false;
  std::optional<MessageStart> message_; // the message being read, from its first frame header
  std::uint64_t idleGeneration_ = 0;
  bool helloTimerArmed_ = false;
  MessageRate rate_{state_->limits().maxMessagesPerSecond}; // constructed after state_
  std::optional<SessionController> controller_; // last: it talks to everything above
};

} // namespace

void startWebSocketSession(WebSocketStream&& ws, std::shared_ptr<SharedState> state, std::string address,
                           http::request<http::string_body> request, std::optional<AccessRefusal> refused) {
  std::make_shared<WebSocketSession>(std::move(ws), std::move(state), std::move(address))
      ->run(std::move(request), std::move(refused));
}

} // namespace apbr::server
