#pragma once
// Deterministic mutations of valid messages for the fuzz and schema-agreement tests: structural
// ones (a node of the JSON replaced, removed, duplicated, renamed) that stay valid JSON and probe
// the field rules, and byte-level ones that probe the JSON parser.
#include <nlohmann/json.hpp>

#include <cstdint>
#include <functional>
#include <random>
#include <string>
#include <vector>

namespace apbr::protocol::test {

class Mutator {
public:
  explicit Mutator(std::uint64_t seed) : rng_(seed) {}

  /// `text` must be valid JSON. Returns valid JSON that differs from it in one place.
  std::string mutateStructure(const std::string& text) {
    nlohmann::ordered_json root = nlohmann::ordered_json::parse(text);
    std::vector<nlohmann::ordered_json*> nodes;
    collect(root, nodes);
    nlohmann::ordered_json& node = *nodes[pick(nodes.size())];
    switch (pick(6)) {
    case 0: node = poolValue(); break;
    case 1: node = nearbyNumber(node); break;
    case 2:
      if (node.is_object() && !node.empty()) {
        auto it = node.begin();
        std::advance(it, static_cast<std::ptrdiff_t>(pick(node.size())));
        const std::string key = it.key(); // a copy: erasing invalidates the element's own key
        node.erase(key);
      } else if (node.is_array() && !node.empty()) {
        node.erase(node.begin() + static_cast<std::ptrdiff_t>(pick(node.size())));
      } else {
        node = poolValue();
      }
      break;
    case 3:
      if (node.is_object()) node[poolKey()] = poolValue();
      else if (node.is_array() && !node.empty()) node.push_back(node[pick(node.size())]);
      else node = poolValue();
      break;
    case 4:
      if (node.is_object() && !node.empty()) {
        auto it = node.begin();
        std::advance(it, static_cast<std::ptrdiff_t>(pick(node.size())));
        const std::string from = it.key();
        nlohmann::ordered_json value = it.value();
        node.erase(from);
        node[poolKey()] = std::move(value);
      } else {
        node = poolString();
      }
      break;
    default: node = poolString(); break;
    }
    return root.dump();
  }

  /// Any bytes: flips, insertions, deletions, truncations, repeated slices.
  std::string mutateBytes(const std::string& text) {
    std::string out = text;
    const int edits = 1 + static_cast<int>(pick(3));
    for (int e = 0; e < edits; ++e) {
      const std::size_t at = out.empty() ? 0 : pick(out.size());
      switch (pick(6)) {
      case 0: if (!out.empty()) out[at] = static_cast<char>(out[at] ^ (1 << pick(8))); break;
      case 1: out.insert(out.begin() + static_cast<std::ptrdiff_t>(at), static_cast<char>(pick(256))); break;
      case 2: if (!out.empty()) out.erase(at, 1 + pick(4)); break;
      case 3: out.resize(at); break;
      case 4: {
        static const std::string kJsonBytes = "{[\"\\,:]}0e-.tfn";
        out.insert(at, 1, kJsonBytes[pick(kJsonBytes.size())]);
        break;
      }
      default:
        if (!out.empty()) out.insert(at, out.substr(pick(out.size()), 1 + pick(16)));
        break;
      }
    }
    return out;
  }

  std::size_t pick(std::size_t n) { return std::uniform_int_distribution<std::size_t>(0, n - 1)(rng_); }

private:
  static void collect(nlohmann::ordered_json& node, std::vector<nlohmann::ordered_json*>& nodes) {
    nodes.push_back(&node);
    if (node.is_structured())
      for (auto& child : node) collect(child, nodes);
  }

  nlohmann::ordered_json poolValue() {
    static const std::vector<std::function<nlohmann::ordered_json()>> pool{
        [] { return nlohmann::ordered_json(nullptr); },
        [] { return nlohmann::ordered_json(true); },
        [] { return nlohmann::ordered_json(false); },
        [] { return nlohmann::ordered_json(0); },
        [] { return nlohmann::ordered_json(-1); },
        [] { return nlohmann::ordered_json(1); },
        [] { return nlohmann::ordered_json(0.5); },
        [] { return nlohmann::ordered_json(2.0); },
        [] { return nlohmann::ordered_json(4097); },
        [] { return nlohmann::ordered_json(1e300); },
        [] { return nlohmann::ordered_json(std::uint64_t{18446744073709551615u}); },
        [] { return nlohmann::ordered_json(""); },
        [] { return nlohmann::ordered_json::array(); },
        [] { return nlohmann::ordered_json::array({0, 0, 0}); },
        [] { return nlohmann::ordered_json::array({1, 2, 3, 4}); },
        [] { return nlohmann::ordered_json::object(); },
        [] { return nlohmann::ordered_json{{"ensembles", 8}}; },
        [] { return nlohmann::ordered_json{{"width", 10}, {"height", 20}}; },
    };
    if (pick(3) == 0) return poolString();
    return pool[pick(pool.size())]();
  }

  nlohmann::ordered_json nearbyNumber(const nlohmann::ordered_json& node) {
    static const std::vector<double> edges{0.0, 1.0, -1.0, 0.1, 0.09, 1.01, 100.0, 101.0, 179.99, 180.0, 3600.0, 3601.0,
                                           4096.0, 4097.0, 9999.0, 10000.0, 16384.0, 16385.0, 1e15, 1.0000001e15,
                                           9007199254740991.0, 9007199254740992.0, 999999.0, 1e6, -0.0};
    if (!node.is_number() || pick(2) == 0) {
      const double edge = edges[pick(edges.size())];
      // Half as integers, half as floats: both spellings of an integer must behave alike.
      if (pick(2) == 0 && edge == static_cast<double>(static_cast<std::int64_t>(edge)))
        return nlohmann::ordered_json(static_cast<std::int64_t>(edge));
      return nlohmann::ordered_json(edge);
    }
    const double value = node.get<double>();
    static const std::vector<double> factors{-1.0, 0.5, 2.0, 1e6, 1e-6};
    return nlohmann::ordered_json(value * factors[pick(factors.size())] + (pick(2) == 0 ? 0.5 : 0.0));
  }

  nlohmann::ordered_json poolString() {
    static const std::vector<std::string> pool{
        "perspective", "orthographic", "auto",   "opbr",   "ipbr",   "jpeg",  "png",    "data",
        "normalized",  "stochastic",   "expected", "camera", "hello", "wait", "frame", "stats",
        "fits",        "completed",    "uint8",  "internal", "x",    "",      "\u00e9\u20ac"};
    if (pick(12) == 0) return nlohmann::ordered_json(std::string(pick(2) == 0 ? 256 : 257, 'a'));
    return nlohmann::ordered_json(pool[pick(pool.size())]);
  }

  std::string poolKey() {
    static const std::vector<std::string> keys{
        "type", "id", "request_id", "eye", "up", "far", "step", "play", "colour", "color", "opacity", "preset",
        "domain", "dt_ref", "mode", "target_quality", "commands", "seconds", "frame", "viewport", "bogus", "fps",
        "range", "codec", "width", "limits"};
    return keys[pick(keys.size())];
  }

  std::mt19937_64 rng_;
};

} // namespace apbr::protocol::test
