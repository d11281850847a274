#include "strict_json.hpp"

#include "apbr/protocol/client_text.hpp"
#include "apbr/protocol/limits.hpp"

#include <cmath>
#include <limits>
#include <vector>

namespace apbr::protocol::detail {

namespace {

// Client text in error paths and messages is escaped (client_text.hpp): a key or value may hold
// newlines, escape characters or NUL.
constexpr std::size_t kQuotedCodePoints = kMaxEchoedCodePoints;

/// Builds the DOM from SAX events, keeping enough of the path to name where a failure happened.
class StrictDomBuilder final : public nlohmann::json_sax<Json> {
public:
  explicit StrictDomBuilder(std::int64_t maxDepth) : maxDepth_(maxDepth) {}

  bool null() override { return place(Json(nullptr)); }
  bool boolean(bool value) override { return place(Json(value)); }
  bool number_integer(number_integer_t value) override { return place(Json(value)); }
  bool number_unsigned(number_unsigned_t value) override { return place(Json(value)); }
  bool number_float(number_float_t value, const string_t& /*literal*/) override { return place(Json(value)); }
  bool string(string_t& value) override {
    if (levels_.size() == 1 && levels_[0].node->is_object() && levels_[0].key == "type")
      rootType_ = value.substr(0, 64);
    return place(Json(std::move(value)));
  }
  bool binary(binary_t& /*value*/) override { return fail(ErrorCode::BadJson, "binary values are not JSON"); }
  bool start_object(std::size_t /*elements*/) override { return open(Json::object()); }
  bool key(string_t& key) override {
    Level& top = levels_.back();
    if (static_cast<std::int64_t>(top.node->size()) >= kMaxObjectMembers) {
      top.expectingValue = false;
      return fail(ErrorCode::TooLarge, "an object with more than " + std::to_string(kMaxObjectMembers) + " members");
    }
    const bool duplicate = top.node->contains(key);
    top.key = std::move(key);
    top.expectingValue = true;
    if (duplicate) return fail(ErrorCode::BadJson, "key given twice");
    return true;
  }
  bool end_object() override { return close(); }
  bool start_array(std::size_t /*elements*/) override { return open(Json::array()); }
  bool end_array() override { return close(); }
  bool parse_error(std::size_t /*position*/, const std::string& lastToken, const Json::exception& error) override {
    // nlohmann reports an overflowing number literal as out_of_range.406; everything else is
    // a syntax or encoding error.
    if (error.id == 406) return fail(ErrorCode::OutOfRange, "number " + printable(lastToken, 32) + " overflows a double");
    std::string what = error.what();
    if (const auto bracket = what.find("] "); bracket != std::string::npos) what.erase(0, bracket + 2);
    // The "last read" excerpt repeats the client's bytes (perhaps invalid UTF-8, perhaps long).
    if (const auto lastRead = what.find("; last read:"); lastRead != std::string::npos) what.erase(lastRead);
    return fail(ErrorCode::BadJson, "not valid JSON: " + what);
  }

  Json& root() { return root_; }
  const std::string& rootType() const { return rootType_; }
  bool failed() const { return failure_.has_value(); }
  ErrorCode failureCode() const { return failure_->code; }
  const std::string& failurePath() const { return failure_->path; }
  const std::string& failureDetail() const { return failure_->detail; }

private:
  struct Level {
    Json* node;
    std::string key;         // objects: the last key read
    bool expectingValue = false;
  };
  struct Failure {
    ErrorCode code;
    std::string path;
    std::string detail;
  };

  bool place(Json&& value) {
    placeNode(std::move(value));
    return true;
  }

  // Pointers to nodes stay valid: a node's container grows only after the node is complete.
  Json* placeNode(Json&& value) {
    if (levels_.empty()) {
      root_ = std::move(value);
      return &root_;
    }
    Level& top = levels_.back();
    if (top.node->is_array()) {
      auto& array = top.node->get_ref<Json::array_t&>();
      array.push_back(std::move(value));
      return &array.back();
    }
    top.expectingValue = false;
    auto& object = top.node->get_ref<Json::object_t&>();
    return &object.emplace(top.key, std::move(value)).first->second;
  }

  bool open(Json&& container) {
    if (static_cast<std::int64_t>(levels_.size()) >= maxDepth_)
      return fail(ErrorCode::TooLarge, "nested deeper than " + std::to_string(maxDepth_) + " levels");
    Json* node = placeNode(std::move(container));
    levels_.push_back({node, {}, false});
    return true;
  }

  bool close() {
    levels_.pop_back();
    return true;
  }

  bool fail(ErrorCode code, std::string detail) {
    failure_ = Failure{code, currentPath(), std::move(detail)};
    return false;
  }

  std::string currentPath() const {
    std::string path;
    for (std::size_t i = 0; i < levels_.size(); ++i) {
      const Level& level = levels_[i];
      const bool deepest = i + 1 == levels_.size();
      if (level.node->is_array()) {
        // Above the deepest level we are inside the last element; at it, reading the next one.
        const std::size_t size = level.node->size();
        path += "[" + std::to_string(deepest ? size : size - 1) + "]";
      } else if (!deepest || level.expectingValue) {
        path += "." + printable(level.key, kQuotedCodePoints);
      }
    }
    return path;
  }

  std::int64_t maxDepth_;
  Json root_;
  std::vector<Level> levels_;
  std::string rootType_;
  std::optional<Failure> failure_;
};

std::string rootName(const std::string& type, std::span<const std::string_view> knownTypes) {
  for (const auto known : knownTypes)
    if (known == type) return type;
  return "message";
}

} // namespace

Json parseStrictJson(std::string_view text, std::int64_t maxBytes, std::int64_t maxDepth,
                     std::span<const std::string_view> knownTypes) {
  if (static_cast<std::int64_t>(text.size()) > maxBytes)
    throw ProtocolError(ErrorCode::TooLarge, "message: " + std::to_string(text.size()) +
                                                 " bytes is over the limit of " + std::to_string(maxBytes));
  // nlohmann skips a byte-order mark; RFC 8259 forbids sending one and other parsers (Python's)
  // reject it, so we do too.
  if (text.starts_with("\xEF\xBB\xBF"))
    throw ProtocolError(ErrorCode::BadJson, "message: not valid JSON: starts with a byte-order mark");
  StrictDomBuilder builder(maxDepth);
  bool ok = false;
  try {
    ok = Json::sax_parse(text.data(), text.data() + text.size(), &builder, Json::input_format_t::json,
                         /*strict=*/true, /*ignore_comments=*/false);
  } catch (const Json::exception& e) {
    // nlohmann quotes the bytes it stopped at: escaped, as any client text.
    throw ProtocolError(ErrorCode::BadJson, "message: not valid JSON: " + printable(e.what(), 256));
  }
  if (!ok || builder.failed()) {
    if (!builder.failed()) throw ProtocolError(ErrorCode::BadJson, "message: not valid JSON");
    throw ProtocolError(builder.failureCode(),
                        rootName(builder.rootType(), knownTypes) + builder.failurePath() + ": " + builder.failureDetail());
  }
  if (!builder.root().is_object()) throw ProtocolError(ErrorCode::BadJson, "message: not a JSON object");
  return std::move(builder.root());
}

std::int64_t codePointCount(std::string_view text) {
  std::int64_t count = 0;
  for (const char c : text)
    if ((static_cast<unsigned char>(c) & 0xC0) != 0x80) ++count;
  return count;
}

std::string truncated(std::string_view text, std::int64_t maxCodePoints) {
  std::int64_t count = 0;
  for (std::size_t i = 0; i < text.size(); ++i) {
    if ((static_cast<unsigned char>(text[i]) & 0xC0) != 0x80 && count++ == maxCodePoints)
      return std::string(text.substr(0, i)) + "...";
  }
  return std::string(text);
}

std::string quoted(std::string_view text) { return protocol::quoted(text, kQuotedCodePoints); }

std::string formatNumber(double value) {
  // Integral values as integers ("200 is outside (0, 180)"), the rest as nlohmann writes them
  // (shortest text that reads back the same).
  if (std::trunc(value) == value && std::fabs(value) <= static_cast<double>(kMaxSafeInteger))
    return std::to_string(static_cast<std::int64_t>(value));
  return dumpJson(Json(value));
}

std::string NumberRange::describe() const {
  return std::string(lowExclusive ? "(" : "[") + formatNumber(low) + ", " + formatNumber(high) + (highExclusive ? ")" : "]");
}

void Value::fail(ErrorCode code, const std::string& what) const { throw ProtocolError(code, path_ + ": " + what); }

double Value::number(const NumberRange& range) const {
  if (!json_->is_number()) fail(ErrorCode::BadValue, "not a number");
  const double value = json_->get<double>();
  const bool below = range.lowExclusive ? !(value > range.low) : !(value >= range.low);
  const bool above = range.highExclusive ? !(value < range.high) : !(value <= range.high);
  if (below || above) fail(ErrorCode::OutOfRange, formatNumber(value) + " is outside " + range.describe());
  return value;
}

std::int64_t Value::integer(std::int64_t low, std::int64_t high) const {
  const auto outside = [&](const std::string& shown) {
    fail(ErrorCode::OutOfRange, shown + " is outside [" + std::to_string(low) + ", " + std::to_string(high) + "]");
  };
  if (json_->is_number_unsigned()) {
    const auto value = json_->get<std::uint64_t>();
    if (high < 0 || value > static_cast<std::uint64_t>(high)) outside(std::to_string(value));
    const auto signedValue = static_cast<std::int64_t>(value);
    if (signedValue < low) outside(std::to_string(value));
    return signedValue;
  }
  if (json_->is_number_integer()) {
    const auto value = json_->get<std::int64_t>();
    if (value < low || value > high) outside(std::to_string(value));
    return value;
  }
  // 2.0 is the integer 2, as JSON Schema says: a client's JSON library may write it that way.
  if (json_->is_number_float()) {
    const double value = json_->get<double>();
    if (std::trunc(value) != value) fail(ErrorCode::BadValue, formatNumber(value) + " is not an integer");
    // The first test keeps the cast below defined whatever the bounds (2^63 is exact in double).
    if (!(std::fabs(value) < 9223372036854775808.0) || value < static_cast<double>(low) ||
        value > static_cast<double>(high))
      outside(formatNumber(value));
    return static_cast<std::int64_t>(value);
  }
  fail(ErrorCode::BadValue, "not an integer");
}

bool Value::boolean() const {
  if (!json_->is_boolean()) fail(ErrorCode::BadValue, "not a boolean");
  return json_->get<bool>();
}

std::string Value::string(std::int64_t minLength, std::int64_t maxLength) const {
  if (!json_->is_string()) fail(ErrorCode::BadValue, "not a string");
  const auto& text = json_->get_ref<const std::string&>();
  const std::int64_t length = codePointCount(text);
  if (length > maxLength)
    fail(ErrorCode::TooLarge, "a string of " + std::to_string(length) + " code points is over the limit of " +
                                  std::to_string(maxLength));
  if (length < minLength) fail(ErrorCode::BadValue, minLength == 1 ? "must not be empty" : "too short");
  return text;
}

Object Value::object() const {
  if (!json_->is_object()) fail(ErrorCode::BadValue, "not an object");
  return Object(*json_, path_);
}

Array Value::array(std::int64_t minItems, std::int64_t maxItems, std::string_view noun) const {
  if (!json_->is_array()) fail(ErrorCode::BadValue, "not an array");
  const auto size = static_cast<std::int64_t>(json_->size());
  const std::string nouns(noun);
  if (size > maxItems)
    fail(ErrorCode::TooLarge, std::to_string(size) + " " + nouns + " is over the limit of " + std::to_string(maxItems));
  if (size < minItems) fail(ErrorCode::BadValue, minItems == 1 ? "must not be empty" : "needs at least " + std::to_string(minItems) + " " + nouns);
  return Array(*json_, path_);
}

Array Value::tuple(std::int64_t size, std::string_view noun) const {
  if (!json_->is_array()) fail(ErrorCode::BadValue, "not an array");
  if (static_cast<std::int64_t>(json_->size()) != size)
    fail(ErrorCode::BadValue, "expected " + std::to_string(size) + " " + std::string(noun) + ", got " +
                                  std::to_string(json_->size()));
  return Array(*json_, path_);
}

std::array<double, 3> Value::vec3(const NumberRange& range) const {
  const Array items = tuple(3, "numbers");
  return {items.at(0).number(range), items.at(1).number(range), items.at(2).number(range)};
}

void Object::checkKeys(std::span<const std::string_view> known, std::span<const std::string_view> envelope) const {
  for (const auto& [key, value] : json_->items()) {
    (void)value;
    bool ok = false;
    for (const auto k : envelope) ok = ok || k == key;
    for (const auto k : known) ok = ok || k == key;
    if (ok) continue;
    std::string names;
    for (const auto k : envelope) names += (names.empty() ? "" : ", ") + std::string(k);
    for (const auto k : known) names += (names.empty() ? "" : ", ") + std::string(k);
    throw ProtocolError(ErrorCode::UnknownField, path_ + "." + printable(key, kQuotedCodePoints) +
                                                     ": unknown field (known: " + names + ")");
  }
}

bool Object::has(std::string_view key) const { return json_->contains(key); }

Value Object::at(std::string_view key) const {
  const auto it = json_->find(key);
  if (it == json_->end()) throw ProtocolError(ErrorCode::MissingField, path_ + "." + std::string(key) + ": required");
  return Value(*it, path_ + "." + std::string(key));
}

std::optional<Value> Object::find(std::string_view key) const {
  const auto it = json_->find(key);
  if (it == json_->end()) return std::nullopt;
  return Value(*it, path_ + "." + std::string(key));
}

Value Array::at(std::size_t index) const { return Value((*json_)[index], path_ + "[" + std::to_string(index) + "]"); }

Json finiteNumber(double value, std::string_view what) {
  if (!std::isfinite(value))
    throw ProtocolError(ErrorCode::Internal, std::string(what) + ": " + (std::isnan(value) ? "NaN" : "an infinity") +
                                                 " cannot be written as JSON");
  return Json(value);
}

std::string dumpJson(const Json& json) { return json.dump(-1, ' ', false, Json::error_handler_t::replace); }

} // namespace apbr::protocol::detail
