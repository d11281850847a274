// Scripts of a session (protocol/README.md 9): commands run in order, camera and time waiting
// for a frame that shows them, waits on the script timer.
#include "apbr/bridge/errors.hpp"
#include "session_controller.hpp"

#include <algorithm>
#include <type_traits>
#include <variant>

namespace apbr::server {

bool SessionController::takesOver(const protocol::ClientPayload& payload) {
  // README 9: a new open, camera, time, transfer_function, render, resize or script takes over
  // from a running script.
  return std::holds_alternative<protocol::Open>(payload) || std::holds_alternative<protocol::Camera>(payload) ||
         std::holds_alternative<protocol::Time>(payload) ||
         std::holds_alternative<protocol::TransferFunction>(payload) ||
         std::holds_alternative<protocol::Render>(payload) || std::holds_alternative<protocol::Resize>(payload) ||
         std::holds_alternative<protocol::Script>(payload);
}

void SessionController::finishScript(protocol::ScriptStatus status) {
  if (!script_) return;
  protocol::ScriptDone done;
  done.status = status;
  done.commandsRun =
      static_cast<std::int64_t>(status == protocol::ScriptStatus::Completed ? script_->commands.size() : script_->next);
  if (status == protocol::ScriptStatus::Failed) done.commandsRun = std::max<std::int64_t>(0, done.commandsRun - 1);
  done.frames = script_->frames;
  const auto id = script_->id;
  script_.reset();
  transport_.cancelTimer(SessionTimer::Script);
  sendMessage(id, done);
}

void SessionController::continueScriptIfStill() {
  if (script_ && script_->waitStill && view_.phase == ViewPhase::Still) {
    script_->waitStill = false;
    transport_.cancelTimer(SessionTimer::Script);
    runScript();
  }
}

void SessionController::scriptFrameSent(std::uint64_t viewSerial, bool ofScript) {
  if (!script_) return;
  if (ofScript) ++script_->frames;
  if (script_->waitFrame && viewSerial >= *script_->waitFrame) {
    script_->waitFrame.reset();
    runScript();
  } else {
    continueScriptIfStill();
  }
}

void SessionController::armScriptTimer(double seconds) {
  transport_.startTimer(SessionTimer::Script, seconds, [this] {
    if (!script_) return;
    script_->waitTimer = false;
    script_->waitStill = false; // wait_until_still's timeout: go on
    runScript();
  });
}

void SessionController::runScript() {
  // Commands run until one has to wait (for a frame, a time, a still frame) or the end.
  while (script_ && !script_->waitFrame && !script_->waitStill && !script_->waitTimer) {
    if (script_->next == script_->commands.size()) return finishScript(protocol::ScriptStatus::Completed);
    const std::size_t index = script_->next++;
    script_->current = static_cast<std::int64_t>(index);
    const protocol::RequestId id = script_->id;
    try {
      runCommand(id, script_->commands[index]);
    } catch (...) {
      const auto failure = bridge::toProtocolError(std::current_exception(), id);
      replyError(failure.code(), "script.commands[" + std::to_string(index) + "]: " + failure.what(), id);
      finishScript(protocol::ScriptStatus::Failed);
    }
  }
}

void SessionController::runCommand(const protocol::RequestId& id, const protocol::ScriptCommand& command) {
  std::visit(
      [&](const auto& c) {
        using T = std::decay_t<decltype(c)>;
        if constexpr (std::is_same_v<T, protocol::Wait>) {
          script_->waitTimer = true;
          armScriptTimer(c.seconds);
        } else if constexpr (std::is_same_v<T, protocol::WaitUntilStill>) {
          if (view_.phase == ViewPhase::Still && !view_.inFlight) return;
          script_->waitStill = true;
          armScriptTimer(c.timeoutSeconds);
        } else {
          dispatch(id, c);
          // README 9: camera and time go on once a frame showing them has been sent.
          if constexpr (std::is_same_v<T, protocol::Camera> || std::is_same_v<T, protocol::Time>)
            if (script_) script_->waitFrame = view_.serial;
        }
      },
      command);
}

} // namespace apbr::server
