// Client text with newlines, escape characters, NUL and invalid UTF-8 in every string field a
// client sends: no error message echoes it raw or cut at the NUL, and no log line carries it.
#include "apbr/protocol/limits.hpp"
#include "fakes.hpp"
#include "session_controller.hpp"
#include "shared_state.hpp"
#include "test_support.hpp"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <spdlog/sinks/base_sink.h>
#include <spdlog/spdlog.h>

#include <memory>
#include <mutex>
#include <string>
#include <vector>

namespace apbr::server::test {
namespace {

/// Keeps every log record's text.
class CapturingSink final : public spdlog::sinks::base_sink<std::mutex> {
public:
  std::vector<std::string> records;

protected:
  void sink_it_(const spdlog::details::log_msg& msg) override { records.emplace_back(msg.payload.data(), msg.payload.size()); }
  void flush_() override {}
};

/// A character a log line or a terminal would act on, or a byte outside valid UTF-8.
bool unsafe(const std::string& text) {
  for (std::size_t i = 0; i < text.size();) {
    const auto c = static_cast<unsigned char>(text[i]);
    if (c < 0x20 || c == 0x7f) return true;
    std::size_t length = c < 0x80 ? 1 : (c >> 5) == 0x6 ? 2 : (c >> 4) == 0xE ? 3 : (c >> 3) == 0x1E ? 4 : 0;
    if (length == 0 || i + length > text.size()) return true;
    for (std::size_t k = 1; k < length; ++k)
      if ((static_cast<unsigned char>(text[i + k]) & 0xC0) != 0x80) return true;
    if (length == 2 && c == 0xC2 && static_cast<unsigned char>(text[i + 1]) < 0xA0) return true; // C1
    i += length;
  }
  return false;
}

/// What the test puts in a string: as JSON text, and as the escaped form an echo must show.
struct Hostile {
  std::string name;
  std::string json;    // inside the JSON string's quotes
  std::string escaped; // as protocol::printable writes it
};
const std::vector<Hostile> kHostile{
    {"newline", "x\\ny", "x\\ny"},
    {"escape", "x\\u001b[2Jy", "x\\u001b[2Jy"},
    {"nul", "x\\u0000y", "x\\u0000y"},
    {"carriage return", "x\\r\\nINFO forged", "x\\r\\nINFO forged"},
};
const std::string kInvalidUtf8 = "x\xff\xfey";

/// Every string field a client message has, with S where the string goes.
const std::vector<std::string> kStringFields{
    R"({"type":"hello","protocol":1,"viewport":{"width":8,"height":8},"client":"S"})",
    R"({"type":"open","dataset":"S"})",
    R"({"type":"transfer_function","field":"S","preset":"rbc"})",
    R"({"type":"transfer_function","field":"rbc","preset":"S"})",
    R"({"type":"histogram_request","field":"S"})",
    R"({"type":"camera","eye":[0,0,5],"target":[0,0,0],"projection":"S"})",
    R"({"type":"render","mode":"S"})",
    R"({"type":"render","estimator":"S"})",
    R"({"type":"render","codec":"S"})",
    R"({"type":"transfer_function","field":"rbc","domain":"S","colour":[[0,1,1,1]],"opacity":[[0,1]]})",
    R"({"type":"S"})",
    R"({"type":"ping","S":1})",
    R"({"type":"ping","id":"S"})",
    R"({"type":"script","commands":[{"type":"open","dataset":"S"}]})",
    R"({"type":"script","commands":[{"type":"S"}]})",
};

std::string with(const std::string& templ, const std::string& text) {
  std::string out = templ;
  out.replace(out.find('S'), 1, text);
  return out;
}

class HostileText : public ControllerFixture {
protected:
  void SetUp() override {
    ControllerFixture::SetUp();
    sink = std::make_shared<CapturingSink>();
    previous = spdlog::default_logger();
    auto logger = std::make_shared<spdlog::logger>("capture", sink);
    logger->set_level(spdlog::level::trace);
    spdlog::set_default_logger(logger);
  }
  void TearDown() override {
    ControllerFixture::TearDown();
    spdlog::set_default_logger(previous);
  }
  /// hello and open, with the histograms answered.
  void openTiny() {
    controller->handle(R"({"type":"hello","id":1,"protocol":1,"viewport":{"width":8,"height":8}})");
    controller->handle(R"({"type":"open","id":2,"dataset":"tiny"})");
    const auto fields = transport.payloads<protocol::Opened>().at(0).transferFunctions.size();
    ASSERT_TRUE(transport.runPostedFromOtherThreads(static_cast<int>(fields)));
  }
  /// The raw error texts sent since `from` (the wire's JSON strings, decoded).
  std::vector<std::string> errorTexts(std::size_t from) const {
    std::vector<std::string> out;
    for (std::size_t i = from; i < transport.sent.size(); ++i) {
      if (transport.sent[i].binary) continue;
      const auto j = nlohmann::json::parse(transport.sent[i].bytes);
      if (j.at("type") == "error") out.push_back(j.at("message").get<std::string>());
    }
    return out;
  }

  std::shared_ptr<CapturingSink> sink;
  std::shared_ptr<spdlog::logger> previous;
};

TEST_F(HostileText, NoErrorMessageOrLogLineCarriesControlCharactersAndEchoesAreEscapedWhole) {
  openTiny();
  int echoed = 0;
  for (const auto& field : kStringFields) {
    for (const auto& hostile : kHostile) {
      const std::size_t from = transport.sent.size();
      const std::size_t logged = sink->records.size();
      controller->handle(with(field, hostile.json));
      for (const auto& text : errorTexts(from)) {
        EXPECT_FALSE(unsafe(text)) << field << " / " << hostile.name << ": " << text;
        if (text.find(hostile.escaped) != std::string::npos) ++echoed;
        // The NUL neither cuts the message nor slips through unescaped.
        EXPECT_EQ(text.find("x\\u0000") != std::string::npos, text.find("x\\u0000y") != std::string::npos) << text;
      }
      for (std::size_t i = logged; i < sink->records.size(); ++i)
        EXPECT_FALSE(unsafe(sink->records[i])) << field << " / " << hostile.name << ": " << sink->records[i];
      controller->handle(R"({"type":"ping","id":"after"})"); // the session goes on
      EXPECT_FALSE(transport.closing()) << field;
    }
  }
  // Every field that names something the server looks up (dataset, field, preset, enum value,
  // type, key) echoes it: most of the combinations above.
  EXPECT_GE(echoed, 4 * 10);
}

TEST_F(HostileText, InvalidUtf8AnywhereIsBadJsonAndNeverReachesTheLog) {
  openTiny();
  for (const auto& field : kStringFields) {
    const std::size_t from = transport.sent.size();
    const std::size_t logged = sink->records.size();
    controller->handle(with(field, kInvalidUtf8));
    const auto errors = transport.payloads<protocol::ErrorReply>();
    ASSERT_FALSE(errors.empty());
    EXPECT_EQ(errors.back().code, protocol::ErrorCode::BadJson) << field;
    for (const auto& text : errorTexts(from)) EXPECT_FALSE(unsafe(text)) << text;
    for (std::size_t i = logged; i < sink->records.size(); ++i) EXPECT_FALSE(unsafe(sink->records[i])) << sink->records[i];
  }
  EXPECT_FALSE(transport.closing());
}

TEST_F(HostileText, TheHelloClientNameIsLoggedEscaped) {
  controller->handle(R"({"type":"hello","protocol":1,"viewport":{"width":8,"height":8},"client":"web\nERROR forged\u0000tail"})");
  bool found = false;
  for (const auto& record : sink->records) {
    EXPECT_FALSE(unsafe(record)) << record;
    if (record.find("'web\\nERROR forged\\u0000tail'") != std::string::npos) found = true;
  }
  EXPECT_TRUE(found);
}

TEST_F(HostileText, ErrorsNameTheDatasetAsTheClientOpenedIt) {
  openTiny();
  controller->handle(R"({"type":"histogram_request","id":3,"field":"nope"})");
  const auto errors = transport.payloads<protocol::ErrorReply>();
  ASSERT_FALSE(errors.empty());
  EXPECT_EQ(errors.back().code, protocol::ErrorCode::BadValue);
  EXPECT_NE(errors.back().message.find("no field 'nope' in dataset 'tiny'"), std::string::npos) << errors.back().message;
}

} // namespace
} // namespace apbr::server::test
