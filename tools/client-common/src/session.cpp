// The scripted WebSocket sessions and the runner that drives them (the HTTP side and the /metrics
// sampler are in http_client.cpp). The shape is the Beast client examples': resolve, connect,
// handshake, then do_read/on_read; one write in flight with a bounded queue behind it.
#include "client_internal.hpp"

#include "apbr/client/malformed.hpp"

#include "apbr/protocol/frame.hpp"
#include "apbr/protocol/json_codec.hpp"
#include "apbr/protocol/limits.hpp"
#include "apbr/renderer/errors.hpp"

#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/strand.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>

#include <algorithm>
#include <atomic>
#include <charconv>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <deque>
#include <random>
#include <sstream>
#include <thread>

namespace apbr::client {

namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
namespace net = detail::net;
using detail::Clock;
using detail::RunState;
using detail::seconds;
using detail::since;
using detail::tcp;

namespace {

// Written bounds (STYLE.md habit 8).
// A session sends one view message at a time plus one ack per frame (at most
// max_unacked_frames <= 64 in flight), so the queue never holds more than a few; beyond this the
// server does not read and the session gives up.
constexpr std::size_t kMaxQueuedWrites = 128;
constexpr auto kCloseTimeout = std::chrono::seconds(5);
// Request ids of recently sent view messages, to tell which command a frame shows; frames show
// at most the last max_unacked_frames + 1 of them, as a session waits for each.
constexpr std::size_t kRecentRequests = 16;

bool benign(beast::error_code ec) {
  return ec == net::error::operation_aborted || ec == websocket::error::closed || ec == net::error::eof;
}

/// One step of a script: a message to send (waiting for its first frame where it causes one), or
/// a wait.
struct Action {
  enum class Kind { Send, Wait, WaitUntilStill } kind = Kind::Send;
  protocol::ClientPayload payload = protocol::Ping{};
  std::int64_t pathFrame = -1;
  double seconds = 0.0; // Wait: how long; WaitUntilStill: the timeout
};

class Session : public std::enable_shared_from_this<Session> {
public:
  Session(net::io_context& ioc, SessionOptions options, SessionResult& result, std::shared_ptr<RunState> run)
      : resolver_(net::make_strand(ioc)), ws_(resolver_.get_executor()), timer_(resolver_.get_executor()),
        deadline_(resolver_.get_executor()), malformedTimer_(resolver_.get_executor()), options_(std::move(options)),
        result_(result), run_(std::move(run)), random_(std::random_device{}()), malformedRandom_(options_.malformedSeed) {
    if (!(options_.malformedRate >= 0.0 && options_.malformedRate <= kMaxMalformedRate))
      throw std::invalid_argument("the malformed rate must be in 0.." + std::to_string(int(kMaxMalformedRate)) + " a second");
  }

  void start() {
    net::dispatch(resolver_.get_executor(), [self = shared_from_this()] { self->resolve(); });
  }

private:
  using Id = std::int64_t;

  void resolve() {
    if (options_.durationSeconds) {
      deadline_.expires_after(seconds(*options_.durationSeconds));
      deadline_.async_wait([self = shared_from_this()](beast::error_code ec) {
        if (!ec) self->finish(true, "");
      });
    }
    resolver_.async_resolve(options_.endpoint.host, options_.endpoint.port,
                            beast::bind_front_handler(&Session::onResolve, shared_from_this()));
  }

  void onResolve(beast::error_code ec, tcp::resolver::results_type results) {
    if (ec) return finish(false, "resolve " + options_.endpoint.host + ": " + ec.message());
    beast::get_lowest_layer(ws_).expires_after(seconds(options_.connectTimeoutSeconds));
    beast::get_lowest_layer(ws_).async_connect(results, beast::bind_front_handler(&Session::onConnect, shared_from_this()));
  }

  void onConnect(beast::error_code ec, tcp::resolver::results_type::endpoint_type endpoint) {
    if (done_) return;
    if (ec) return finish(false, "connect " + options_.endpoint.host + ":" + options_.endpoint.port + ": " + ec.message());
    beast::get_lowest_layer(ws_).expires_never(); // the websocket stream has its own timeouts
    auto timeouts = websocket::stream_base::timeout::suggested(beast::role_type::client);
    timeouts.handshake_timeout = seconds(options_.connectTimeoutSeconds);
    ws_.set_option(timeouts);
    ws_.read_message_max(protocol::kMaxServerMessageBytes);
    host_ = options_.endpoint.host + ":" + std::to_string(endpoint.port());
    if (!options_.endpoint.token.empty())
      ws_.set_option(websocket::stream_base::decorator([token = options_.endpoint.token](websocket::request_type& request) {
        request.set(http::field::authorization, "Bearer " + token);
      }));
    ws_.async_handshake(host_, options_.endpoint.target,
                        beast::bind_front_handler(&Session::onHandshake, shared_from_this()));
  }

  void onHandshake(beast::error_code ec) {
    if (done_) return;
    if (ec) return finish(false, "websocket handshake " + options_.endpoint.target + ": " + ec.message());
    result_.connected = true;
    connected_ = Clock::now();
    doRead();
    protocol::Hello hello;
    hello.viewport = options_.script->viewport;
    viewport_ = hello.viewport;
    hello.client = options_.clientName;
    const Id id = nextId_++;
    send({id, hello});
    awaiting_ = Awaiting::Welcome;
    awaitedId_ = id;
    armTimer(options_.script->frameTimeoutSeconds, "no welcome");
  }

  // ------------------------------------------------------------------ reading

  void doRead() { ws_.async_read(buffer_, beast::bind_front_handler(&Session::onRead, shared_from_this())); }

  void onRead(beast::error_code ec, std::size_t) {
    if (ec) {
      if (!done_) finish(false, "connection lost: " + ec.message());
      else if (!closeSent_) closed(); // the close is not started yet: nothing else will end it
      return;
    }
    // After finish() the session only reads on until the close completes (Beast answers the
    // server's close frame from within this read).
    if (!done_) {
      try {
        if (ws_.got_text()) onText(beast::buffers_to_string(buffer_.data()));
        else onBinary();
      } catch (const protocol::ProtocolError& e) {
        // The server broke the protocol: nothing after it can be trusted.
        finish(false, std::string("bad message from the server: ") + e.what());
      } catch (const std::exception& e) {
        finish(false, e.what());
      }
    }
    buffer_.consume(buffer_.size());
    doRead();
  }

  void onText(const std::string& text) {
    const auto message = protocol::parseServerMessage(text);
    std::visit([&](const auto& payload) { onMessage(message.requestId, payload); }, message.payload);
  }

  void onMessage(const protocol::RequestId& id, const protocol::Welcome& welcome) {
    result_.sessionId = welcome.session;
    result_.budgetBytes = welcome.budgetBytes;
    limits_ = welcome.limits;
    if (awaiting_ != Awaiting::Welcome || id != protocol::RequestId(awaitedId_)) return;
    // README 4: the datasets message follows; open may be sent at once.
    protocol::Open open;
    open.dataset = options_.dataset;
    const Id openId = nextId_++;
    remember(openId, -1, -1);
    send({openId, open});
    sentAt_ = Clock::now();
    awaiting_ = Awaiting::Opened;
    awaitedId_ = openId;
    armTimer(options_.script->frameTimeoutSeconds, "no answer to open");
  }

  void onMessage(const protocol::RequestId& id, const protocol::Opened& opened) {
    openedCamera_ = toRenderer(opened.camera);
    openedTransferFunctions_ = opened.transferFunctions;
    camera_ = opened.camera;
    playback_ = opened.time;
    render_ = opened.render;
    if (!malformedStarted_ && options_.malformedRate > 0.0 && !openedTransferFunctions_.empty()) {
      malformedStarted_ = true;
      scheduleMalformed();
    }
    if (awaiting_ == Awaiting::Opened && id == protocol::RequestId(awaitedId_)) {
      awaiting_ = Awaiting::Frame; // the open's first frame; awaitedId_ stays
      armTimer(options_.script->frameTimeoutSeconds, "no frame after open");
    }
  }

  void onMessage(const protocol::RequestId&, const protocol::Stats& stats) {
    result_.lastStats = stats;
    // README 6.4: still means the target is reached and nothing is being rendered.
    if (awaiting_ == Awaiting::Still && stats.still && lastFrame_ && *lastFrame_ >= stillSince_) endWait();
  }

  void endWait() {
    awaiting_ = Awaiting::None;
    timer_.cancel();
    next();
  }
  void onMessage(const protocol::RequestId&, const protocol::DatasetList&) {}
  void onMessage(const protocol::RequestId&, const protocol::Histogram&) {}
  void onMessage(const protocol::RequestId&, const protocol::Pong&) {}
  void onMessage(const protocol::RequestId&, const protocol::ScriptDone&) {}

  void onMessage(const protocol::RequestId& id, const protocol::ErrorReply& error) {
    const std::string code(protocol::wireName(error.code));
    const std::string text = code + ": " + error.message;
    if (error.code == protocol::ErrorCode::RateLimited) ++result_.rateLimited;
    // One bad message awaits its answer at a time, so an error with its request id (null for
    // those whose id the parser cannot read) answers it. A rate_limited error is not an answer:
    // the server dropped some message unread, perhaps this one, which then times out.
    if (malformed_ && id == malformed_->message.answerId && error.code != protocol::ErrorCode::RateLimited) {
      const std::string kind(malformedKindName(malformed_->message.kind));
      const auto expected = malformed_->message.expected;
      malformed_.reset();
      if (error.code == expected) {
        ++result_.malformed[kind].answered;
        return;
      }
      unexpected(kind + ": expected " + std::string(protocol::wireName(expected)) + ", got " + text);
    } else if (error.code != protocol::ErrorCode::RateLimited && error.code != protocol::ErrorCode::ServerFull) {
      unexpected(text);
    }
    ++result_.errorCount;
    ++result_.errorsByCode[code];
    if (result_.errors.size() < kMaxErrorTexts) result_.errors.push_back(text);
    if (error.code == protocol::ErrorCode::ServerFull) {
      result_.refused = true;
      return finish(false, "refused: " + text);
    }
    if (error.fatal || !options_.loop) return finish(false, "server error " + text);
    // Looping under load: an error that answers what the session waits for ends that wait (the
    // message was rejected, so no frame will show it); the session goes on.
    if (awaiting_ != Awaiting::None && id == protocol::RequestId(awaitedId_)) {
      if (awaiting_ == Awaiting::Welcome || awaiting_ == Awaiting::Opened)
        return finish(false, "server error " + text);
      awaiting_ = Awaiting::None;
      timer_.cancel();
      next();
    }
  }

  void onBinary() {
    const auto bytes = buffer_.data();
    const auto decoded = protocol::decodeFrame(
        std::span(static_cast<const std::byte*>(bytes.data()), bytes.size()));
    const auto now = Clock::now();
    FrameRecord record;
    record.index = ++result_.frames;
    record.header = decoded.header;
    record.messageBytes = static_cast<std::int64_t>(bytes.size());
    record.seconds = since(connected_, now);
    record.loop = result_.loops;
    if (const auto* id = decoded.header.requestId ? std::get_if<std::int64_t>(&*decoded.header.requestId) : nullptr)
      for (const auto& sent : recent_)
        if (sent.id == *id) {
          record.command = sent.command;
          record.pathFrame = sent.pathFrame;
        }
    const bool answers = (awaiting_ == Awaiting::Frame || awaiting_ == Awaiting::Opened) &&
                         decoded.header.requestId == protocol::RequestId(awaitedId_);
    if (answers) record.latencyMs = 1000.0 * since(sentAt_, now);
    // README 5.5: while playing, the server's clock moves the step, and a paused session stays
    // at the step last shown. The client follows it from the frames, else a time message for
    // the step the server already shows would wait for a frame that never comes (the server
    // answers an unchanged state with nothing). A frame that comes while a view change is
    // awaited may be older than that change, so only the answer and later frames count.
    if (answers || (awaiting_ != Awaiting::Frame && awaiting_ != Awaiting::Opened)) playback_.step = decoded.header.step;

    result_.bytes += record.messageBytes;
    if (decoded.header.renderer == protocol::RenderMethod::Ipbr) ++result_.ipbrFrames;
    else ++result_.opbrFrames;
    if (lastMethod_ && *lastMethod_ != decoded.header.renderer) ++result_.rendererChanges;
    lastMethod_ = decoded.header.renderer;
    if (decoded.header.still) ++result_.stillFrames;
    lastFrameId_ = std::max(lastFrameId_, decoded.header.frame);
    result_.malformedFollowedByFrame += malformedSinceFrame_;
    malformedSinceFrame_ = 0;
    if (lastFrame_) result_.longestGapSeconds = std::max(result_.longestGapSeconds, since(*lastFrame_, now));
    else result_.firstFrameSeconds = record.seconds;
    lastFrame_ = now;
    // The next refinement renders the full viewport: a frame at reduced size (moving) predicts
    // its time scaled by the pixels.
    const double fullPixels = double(viewport_.width) * double(viewport_.height) * devicePixelRatio_ * devicePixelRatio_;
    const double framePixels = double(decoded.header.width) * double(decoded.header.height);
    lastRenderSeconds_ = (decoded.header.renderMs + decoded.header.encodeMs) / 1000.0 * std::max(1.0, fullPixels / framePixels);
    if (record.latencyMs) addLatency(*record.latencyMs);
    if (options_.onFrame) options_.onFrame(record, decoded.image);

    // README 8: the frame is drawn (or saved); acknowledge it so that the next one may come.
    send({{}, protocol::Ack{decoded.header.frame}});

    if (answers) {
      awaiting_ = Awaiting::None;
      timer_.cancel();
      next();
    } else if (awaiting_ == Awaiting::Still) {
      if (decoded.header.still) {
        awaiting_ = Awaiting::None;
        timer_.cancel();
        next();
      } else {
        armStillTimer();
      }
    }
  }

  // ------------------------------------------------------------------ bad messages

  void unexpected(const std::string& text) {
    ++result_.unexpectedErrors;
    if (result_.unexpectedTexts.size() < kMaxErrorTexts) result_.unexpectedTexts.push_back(text);
  }

  /// The next bad message after an exponential gap (a Poisson process at malformedRate).
  void scheduleMalformed() {
    std::exponential_distribution<double> gap(options_.malformedRate);
    malformedTimer_.expires_after(seconds(gap(malformedRandom_)));
    malformedTimer_.async_wait([self = shared_from_this()](beast::error_code ec) {
      if (ec || self->done_) return;
      self->sendMalformed();
      self->scheduleMalformed();
    });
  }

  void sendMalformed() {
    if (malformed_) {
      if (Clock::now() - malformed_->sentAt < seconds(kMalformedAnswerTimeoutSeconds)) return; // still awaited
      unexpected(std::string(malformedKindName(malformed_->message.kind)) + ": no answer within " +
                 std::to_string(int(kMalformedAnswerTimeoutSeconds)) + " s");
      malformed_.reset();
    }
    const auto kinds = survivableMalformedKinds();
    std::uniform_int_distribution<std::size_t> pick(0, kinds.size() - 1);
    MalformedContext context;
    context.id = nextId_++;
    context.maxMessageBytes = limits_.maxMessageBytes;
    context.maxJsonDepth = limits_.maxJsonDepth;
    context.field = openedTransferFunctions_.front().field;
    context.lastFrame = lastFrameId_;
    malformed_ = Outstanding{makeMalformed(kinds[pick(malformedRandom_)], context), Clock::now()};
    ++result_.malformed[std::string(malformedKindName(malformed_->message.kind))].sent;
    ++malformedSinceFrame_;
    // The write queue holds the text from here (up to max_message_bytes); the answer needs only
    // the kind, the code and the id.
    sendText(std::move(malformed_->message.text));
  }

  void addLatency(double ms) {
    ++result_.latencyCount;
    if (result_.latenciesMs.size() < kMaxLatencySamples) {
      result_.latenciesMs.push_back(ms);
      return;
    }
    // Reservoir sampling (Vitter's algorithm R): every latency is kept with equal probability.
    std::uniform_int_distribution<std::int64_t> pick(0, result_.latencyCount - 1);
    const auto slot = pick(random_);
    if (slot < static_cast<std::int64_t>(kMaxLatencySamples)) result_.latenciesMs[std::size_t(slot)] = ms;
  }

  // ------------------------------------------------------------------ the script

  /// The next action: from the current command's expansion, else the next command.
  void next() {
    try {
      advance();
    } catch (const std::exception& e) {
      // A command that cannot be expanded (an orbit before open, a field the dataset lacks).
      finish(false, "command " + std::to_string(command_ - 1) + ": " + e.what());
    }
  }

  void advance() {
    while (!done_) {
      if (actions_.empty()) {
        if (command_ >= static_cast<std::int64_t>(options_.script->commands.size())) {
          ++result_.loops;
          if (!options_.loop) return finish(true, "");
          command_ = 0;
        }
        expandCommand(options_.script->commands[std::size_t(command_)]);
        ++command_;
        continue;
      }
      Action action = std::move(actions_.front());
      actions_.pop_front();
      switch (action.kind) {
      case Action::Kind::Send: {
        const Id id = nextId_++;
        remember(id, command_ - 1, action.pathFrame);
        const bool expectsFrame = changesView(action.payload);
        send({id, action.payload});
        if (!expectsFrame) continue;
        sentAt_ = Clock::now();
        awaiting_ = Awaiting::Frame;
        awaitedId_ = id;
        armTimer(options_.script->frameTimeoutSeconds,
                 "no frame for " + std::string(protocol::wireName(action.payload)) + " (command " +
                     std::to_string(command_ - 1) + ")");
        return;
      }
      case Action::Kind::Wait:
        awaiting_ = Awaiting::Duration;
        timer_.expires_after(seconds(action.seconds));
        timer_.async_wait([self = shared_from_this()](beast::error_code ec) {
          if (ec || self->done_ || self->awaiting_ != Awaiting::Duration) return;
          self->awaiting_ = Awaiting::None;
          self->next();
        });
        return;
      case Action::Kind::WaitUntilStill:
        awaiting_ = Awaiting::Still;
        stillDeadline_ = Clock::now() + seconds(action.seconds);
        stillSince_ = Clock::now();
        armStillTimer();
        return;
      }
    }
  }

  /// Whether the server answers the message with a frame, updating what the session knows of its
  /// state. README 3: view changes are answered by frames; render and resize before open change
  /// settings only; and a server with a refined view sends nothing for a message that leaves the
  /// state as it is (the same camera, time or settings again), so no frame is waited for then.
  bool changesView(const protocol::ClientPayload& payload) {
    if (const auto* camera = std::get_if<protocol::Camera>(&payload)) {
      const bool changed = !camera_ || *camera != *camera_;
      camera_ = *camera;
      return changed || !opened();
    }
    if (const auto* time = std::get_if<protocol::Time>(&payload)) {
      auto next = playback_;
      protocol::apply(*time, next);
      const bool changed = next != playback_;
      playback_ = next;
      return changed || !opened();
    }
    if (const auto* render = std::get_if<protocol::Render>(&payload)) {
      auto next = render_;
      protocol::apply(*render, next);
      const bool changed = next != render_;
      render_ = next;
      return changed && opened();
    }
    if (const auto* resize = std::get_if<protocol::Resize>(&payload)) {
      const bool changed = resize->viewport != viewport_ || resize->devicePixelRatio != devicePixelRatio_;
      viewport_ = resize->viewport;
      devicePixelRatio_ = resize->devicePixelRatio;
      return changed && opened();
    }
    return std::holds_alternative<protocol::Open>(payload) || std::holds_alternative<protocol::TransferFunction>(payload);
  }

  void sendAction(protocol::ClientPayload payload, std::int64_t pathFrame = -1) {
    Action action;
    action.payload = std::move(payload);
    action.pathFrame = pathFrame;
    actions_.push_back(std::move(action));
  }

  bool opened() const { return openedCamera_.has_value(); }

  void expandCommand(const Command& command) {
    std::visit(
        [&](const auto& c) {
          using T = std::decay_t<decltype(c)>;
          if constexpr (std::is_same_v<T, protocol::ScriptCommand>) {
            std::visit(
                [&](const auto& p) {
                  using P = std::decay_t<decltype(p)>;
                  Action action;
                  if constexpr (std::is_same_v<P, protocol::Wait>) {
                    action.kind = Action::Kind::Wait;
                    action.seconds = p.seconds;
                    actions_.push_back(action);
                  } else if constexpr (std::is_same_v<P, protocol::WaitUntilStill>) {
                    action.kind = Action::Kind::WaitUntilStill;
                    action.seconds = p.timeoutSeconds;
                    actions_.push_back(action);
                  } else {
                    sendAction(p);
                  }
                },
                c);
          } else if constexpr (std::is_same_v<T, PathCommand>) {
            for (std::int64_t i = 0; i < c.path.frames; ++i) {
              const auto frame = c.path.frame(i);
              // A time message only where the step changes: each message costs a frame.
              if (i == 0 ? frame.step != playback_.step : frame.step != c.path.frame(i - 1).step) {
                protocol::Time time;
                time.step = frame.step;
                sendAction(time, i);
              }
              sendAction(toProtocol(frame.camera), i);
            }
          } else if constexpr (std::is_same_v<T, OrbitCommand> || std::is_same_v<T, ZoomCommand>) {
            if (!opened()) throw renderer::RequestError(std::string(commandName(Command(c))) + ": open a dataset first");
            const auto cameras = expand(c, *openedCamera_);
            for (std::size_t i = 0; i < cameras.size(); ++i) sendAction(toProtocol(cameras[i]), std::int64_t(i));
          } else if constexpr (std::is_same_v<T, TransferFunctionScaleCommand>) {
            if (std::size_t(c.fieldIndex) >= openedTransferFunctions_.size())
              throw renderer::RequestError("tf_scale.field_index: the dataset has " +
                                           std::to_string(openedTransferFunctions_.size()) + " fields");
            auto tf = openedTransferFunctions_[std::size_t(c.fieldIndex)];
            if (auto* points = std::get_if<protocol::TransferFunctionPoints>(&tf.definition))
              for (auto& p : points->opacity) p.alpha = std::min(1.0, p.alpha * c.opacityScale);
            sendAction(tf);
          }
        },
        command);
  }

  // ------------------------------------------------------------------ waits

  void armTimer(double timeoutSeconds, std::string what) {
    timer_.expires_after(seconds(timeoutSeconds));
    timer_.async_wait([self = shared_from_this(), what = std::move(what), timeoutSeconds](beast::error_code ec) {
      if (ec || self->done_) return;
      char text[64];
      std::snprintf(text, sizeof text, " within %g s", timeoutSeconds);
      self->finish(false, "timeout: " + what + text);
    });
  }

  /// wait_until_still ends at a still frame, when no frame has come for still_quiet_seconds, or
  /// at its timeout: the timer is set for the earlier of the last two.
  void armStillTimer() {
    const auto quietFrom = lastFrame_ ? std::max(*lastFrame_, stillSince_) : stillSince_;
    // A refining server renders each refinement about twice as long as the one before (at full
    // size): three times the last render's predicted time is a pause no refinement takes, so
    // the view is as good as it gets.
    const auto quietEnd = quietFrom + seconds(std::max(options_.script->stillQuietSeconds, 3.0 * lastRenderSeconds_));
    timer_.expires_at(std::min(quietEnd, stillDeadline_));
    timer_.async_wait([self = shared_from_this()](beast::error_code ec) {
      if (ec || self->done_ || self->awaiting_ != Awaiting::Still) return;
      if (Clock::now() >= self->stillDeadline_) ++self->result_.stillTimeouts;
      self->awaiting_ = Awaiting::None;
      self->next();
    });
  }

  // ------------------------------------------------------------------ writing

  void remember(Id id, std::int64_t command, std::int64_t pathFrame) {
    recent_.push_back({id, command, pathFrame});
    if (recent_.size() > kRecentRequests) recent_.pop_front();
  }

  void send(protocol::ClientMessage message) { sendText(protocol::serialize(message)); }

  void sendText(std::string text) {
    if (done_) return; // closing: Beast allows no write beside the close
    if (writes_.size() >= kMaxQueuedWrites) return finish(false, "the server does not read: write queue full");
    writes_.push_back(std::move(text));
    if (writes_.size() == 1) doWrite();
  }

  void doWrite() {
    ws_.text(true);
    ws_.async_write(net::buffer(writes_.front()), beast::bind_front_handler(&Session::onWrite, shared_from_this()));
  }

  void onWrite(beast::error_code ec, std::size_t) {
    if (ec) {
      writes_.clear();
      if (!done_) finish(false, "write: " + ec.message());
      return;
    }
    writes_.pop_front();
    if (!writes_.empty()) return doWrite();
    if (done_ && !closeSent_) startClose();
  }

  // ------------------------------------------------------------------ the end

  /// Ends the session once: `completed` says whether it did what it was asked, `failure` why not.
  void finish(bool completed, const std::string& failure) {
    if (done_) return;
    done_ = true;
    result_.completed = completed;
    if (!failure.empty() && result_.failure.empty()) result_.failure = failure;
    timer_.cancel();
    deadline_.cancel();
    malformedTimer_.cancel();
    resolver_.cancel();
    if (malformed_) ++result_.malformedUnansweredAtEnd;
    malformed_.reset();
    if (!result_.connected) {
      beast::error_code ignored;
      beast::get_lowest_layer(ws_).socket().close(ignored);
      return closed();
    }
    // A server that never takes the last write or answers the close must not hold the run: the
    // close has its own limit.
    timer_.expires_after(kCloseTimeout);
    timer_.async_wait([self = shared_from_this()](beast::error_code ec) {
      if (ec) return;
      beast::error_code ignored;
      beast::get_lowest_layer(self->ws_).socket().close(ignored);
      self->closed();
    });
    // Only the write in flight is finished; onWrite starts the close after it.
    if (writes_.size() > 1) writes_.erase(writes_.begin() + 1, writes_.end());
    if (writes_.empty()) startClose();
  }

  void startClose() {
    closeSent_ = true;
    ws_.async_close(websocket::close_code::normal, [self = shared_from_this()](beast::error_code ec) {
      if (ec && !benign(ec) && self->result_.failure.empty()) self->result_.failure = "close: " + ec.message();
      self->timer_.cancel();
      self->closed();
    });
  }

  void closed() {
    if (finished_) return;
    finished_ = true;
    result_.runSeconds = result_.connected ? since(connected_) : 0.0;
    // Under load the time after the last frame counts as a gap too: a session served once and
    // then starved would otherwise show none at all.
    if (options_.loop && result_.connected)
      result_.longestGapSeconds = std::max(result_.longestGapSeconds, lastFrame_ ? since(*lastFrame_) : result_.runSeconds);
    run_->activeSessions.fetch_sub(1);
  }

  enum class Awaiting { None, Welcome, Opened, Frame, Duration, Still };
  struct Outstanding {
    MalformedMessage message;
    Clock::time_point sentAt;
  };
  struct Sent {
    Id id = 0;
    std::int64_t command = -1;
    std::int64_t pathFrame = -1;
  };

  tcp::resolver resolver_;
  websocket::stream<beast::tcp_stream> ws_;
  net::steady_timer timer_;    // the current wait's limit
  net::steady_timer deadline_; // the run's duration
  net::steady_timer malformedTimer_; // the next bad message
  beast::flat_buffer buffer_;  // bounded by read_message_max
  SessionOptions options_;
  SessionResult& result_;
  std::shared_ptr<RunState> run_;
  std::mt19937_64 random_;
  std::mt19937_64 malformedRandom_;
  std::string host_;
  std::deque<std::string> writes_; // at most kMaxQueuedWrites; front() is in flight
  std::deque<Sent> recent_;        // at most kRecentRequests
  std::deque<Action> actions_;     // the current command's expansion, at most kMaxScriptFrames * 2

  Clock::time_point connected_{}, sentAt_{}, stillSince_{}, stillDeadline_{};
  std::optional<Clock::time_point> lastFrame_;
  std::optional<protocol::RenderMethod> lastMethod_;
  std::optional<renderer::Camera> openedCamera_;
  std::vector<protocol::TransferFunction> openedTransferFunctions_;
  double lastRenderSeconds_ = 0.0;
  // What the session's state is on the server, as far as this client changed it.
  std::optional<protocol::Camera> camera_;
  protocol::Playback playback_;
  protocol::RenderSettings render_;
  protocol::Viewport viewport_;
  double devicePixelRatio_ = 1.0;
  std::int64_t command_ = 0;
  Id nextId_ = 1;
  Awaiting awaiting_ = Awaiting::None;
  Id awaitedId_ = 0;
  bool done_ = false;
  bool closeSent_ = false;
  bool finished_ = false;
  protocol::Limits limits_;                 // welcome.limits
  std::optional<Outstanding> malformed_;    // the bad message awaiting its answer
  std::int64_t malformedSinceFrame_ = 0;
  std::int64_t lastFrameId_ = 0;
  bool malformedStarted_ = false;
};

} // namespace

struct SessionRunner::Impl {
  explicit Impl(int n) : threads(n) {}
  int threads;
  net::io_context ioc;
  std::shared_ptr<RunState> run = std::make_shared<RunState>();
  std::vector<std::shared_ptr<Session>> sessions;
  std::vector<std::function<void()>> samplers; // each starts one (detail::makeMetricsSampler)
};

SessionRunner::SessionRunner(int threads) {
  if (threads < 1 || threads > 64) throw std::invalid_argument("threads must be in 1..64");
  impl_ = std::make_unique<Impl>(threads);
}

SessionRunner::~SessionRunner() = default;

void SessionRunner::addSession(SessionOptions options, SessionResult& result) {
  if (!options.script) throw std::invalid_argument("a session needs a script");
  impl_->sessions.push_back(std::make_shared<Session>(impl_->ioc, std::move(options), result, impl_->run));
}

void SessionRunner::sampleMetrics(Endpoint endpoint, double intervalSeconds, MetricsResult& result) {
  if (!(intervalSeconds > 0.0)) throw std::invalid_argument("the metrics interval must be positive");
  impl_->samplers.push_back(detail::makeMetricsSampler(impl_->ioc, std::move(endpoint), intervalSeconds, result, impl_->run));
}

void SessionRunner::run() {
  impl_->run->activeSessions = static_cast<int>(impl_->sessions.size());
  for (auto& session : impl_->sessions) session->start();
  for (auto& startSampler : impl_->samplers) startSampler();
  // The sessions hold themselves alive through their handlers; the list is not needed any more.
  impl_->sessions.clear();
  impl_->samplers.clear();
  std::vector<std::thread> threads;
  for (int i = 1; i < impl_->threads; ++i) threads.emplace_back([this] { impl_->ioc.run(); });
  impl_->ioc.run();
  for (auto& thread : threads) thread.join();
}

} // namespace apbr::client
