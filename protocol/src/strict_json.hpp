#pragma once
// The strict JSON reader under every parser (README section 2): a SAX parse into a DOM that
// rejects what nlohmann would accept silently (duplicate keys, a byte-order mark, deep nesting),
// and readers of typed values that throw ProtocolError naming the field path.
#include "apbr/protocol/errors.hpp"

#include <nlohmann/json.hpp>

#include <array>
#include <cstddef>
#include <cstdint>
#include <initializer_list>
#include <optional>
#include <span>
#include <string>
#include <string_view>

namespace apbr::protocol::detail {

// ordered_json keeps the sender's key order, so that unknown fields are reported in the order
// they were written and the serializer writes "type" first. Its objects search linearly, which
// the member bound (kMaxObjectMembers) keeps cheap.
using Json = nlohmann::ordered_json;

/// Parses a whole message. `maxBytes` is checked before parsing; `knownTypes` name the error
/// path's root: the message's "type" if it was read before the failure and is one of them,
/// else "message". Throws ProtocolError (BadJson, TooLarge, OutOfRange for an overflowing number).
Json parseStrictJson(std::string_view text, std::int64_t maxBytes, std::int64_t maxDepth,
                     std::span<const std::string_view> knownTypes);

/// Code points of a UTF-8 string (the parser has already checked it is valid UTF-8).
std::int64_t codePointCount(std::string_view text);
/// At most `maxCodePoints` code points of `text`, with "..." where it was cut.
std::string truncated(std::string_view text, std::int64_t maxCodePoints);
/// A client's string for an error message: quoted, at most 64 code points.
std::string quoted(std::string_view text);
/// The shortest text that reads back as the same double.
std::string formatNumber(double value);

struct NumberRange {
  double low;
  double high;
  bool lowExclusive = false;
  bool highExclusive = false;
  std::string describe() const; // "[0, 1]", "(0, 180)"
};

inline constexpr double kMaxFinite = 1.7976931348623157e308;
inline constexpr NumberRange kAnyFinite{-kMaxFinite, kMaxFinite};

template <class E>
struct EnumEntry {
  std::string_view name;
  E value;
};

class Object;
class Array;

/// A JSON value at a path ("camera.eye[1]").
class Value {
public:
  Value(const Json& json, std::string path) : json_(&json), path_(std::move(path)) {}

  const Json& json() const { return *json_; }
  const std::string& path() const { return path_; }
  bool isNull() const { return json_->is_null(); }

  [[noreturn]] void fail(ErrorCode code, const std::string& what) const;

  double number(const NumberRange& range) const;
  std::int64_t integer(std::int64_t low, std::int64_t high) const;
  bool boolean() const;
  /// Length bounds in code points; over the maximum is TooLarge, under the minimum BadValue.
  std::string string(std::int64_t minLength, std::int64_t maxLength) const;
  Object object() const;
  /// A list: over maxItems is TooLarge, under minItems BadValue. `noun` names the items in
  /// messages ("points").
  Array array(std::int64_t minItems, std::int64_t maxItems, std::string_view noun = "items") const;
  /// A fixed-size array ([x, y, z], [value, alpha]): any other length is BadValue.
  Array tuple(std::int64_t size, std::string_view noun) const;
  std::array<double, 3> vec3(const NumberRange& range) const;

  template <class E, std::size_t N>
  E enumeration(const std::array<EnumEntry<E>, N>& table) const {
    if (json_->is_string()) {
      const auto& text = json_->get_ref<const std::string&>();
      for (const auto& entry : table)
        if (entry.name == text) return entry.value;
    }
    std::string names;
    for (const auto& entry : table) names += (names.empty() ? "\"" : ", \"") + std::string(entry.name) + "\"";
    fail(ErrorCode::BadValue, (json_->is_string() ? detail::quoted(json_->get_ref<const std::string&>()) : std::string("not a string")) +
                                  " is not one of " + names);
  }

private:
  const Json* json_;
  std::string path_;
};

/// A JSON object at a path, with its allowed keys.
class Object {
public:
  Object(const Json& json, std::string path) : json_(&json), path_(std::move(path)) {}

  const std::string& path() const { return path_; }
  /// UnknownField for the first key not in `known` nor `envelope` ("camera.colour: unknown field
  /// (known: ...)"). `envelope` holds the keys the caller has read already (type, id).
  void checkKeys(std::span<const std::string_view> known, std::span<const std::string_view> envelope = {}) const;
  void checkKeys(std::initializer_list<std::string_view> known, std::span<const std::string_view> envelope = {}) const {
    checkKeys(std::span<const std::string_view>(known.begin(), known.size()), envelope);
  }
  bool has(std::string_view key) const;
  Value at(std::string_view key) const; // MissingField if absent
  std::optional<Value> find(std::string_view key) const;

private:
  const Json* json_;
  std::string path_;
};

/// A JSON array at a path; its length has been checked.
class Array {
public:
  Array(const Json& json, std::string path) : json_(&json), path_(std::move(path)) {}
  std::size_t size() const { return json_->size(); }
  Value at(std::size_t index) const;
  const std::string& path() const { return path_; }

private:
  const Json* json_;
  std::string path_;
};

// Writing: numbers JSON can carry, request ids, and the text.

/// A finite double as JSON; throws ProtocolError{Internal} naming `what` otherwise.
Json finiteNumber(double value, std::string_view what);
/// Compact text; invalid UTF-8 in strings becomes U+FFFD, so that this never throws.
std::string dumpJson(const Json& json);

template <class E, std::size_t N>
std::string_view nameOf(const std::array<EnumEntry<E>, N>& table, E value) {
  for (const auto& entry : table)
    if (entry.value == value) return entry.name;
  return "?"; // unreachable for a valid enum value; an invalid one fails the receiver's parse
}

} // namespace apbr::protocol::detail
