// The JSON Schema and the C++ parser say the same thing (README section 14): on the examples in
// protocol/schema/examples (valid ones accepted by both, invalid ones rejected by both, with the
// error code the file name gives), on everything the serializer writes, and on a few thousand
// mutated messages. The schema side runs protocol/schema/validate.py with Debian's
// python3-jsonschema, which deploy/install-deps.sh installs: without it these tests fail.
#include "mutations.hpp"
#include "sample_messages.hpp"
#include "test_support.hpp"

#include "apbr/protocol/frame.hpp"
#include "apbr/protocol/json_codec.hpp"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <fstream>
#include <map>
#include <set>
#include <sstream>

namespace apbr::protocol {
namespace {

namespace fs = std::filesystem;

fs::path schemaDir() { return apbr::test::sourceDir() / "protocol" / "schema"; }

std::string readFile(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

void writeFile(const fs::path& path, const std::string& text) {
  std::ofstream out(path, std::ios::binary);
  out << text;
}

struct SchemaVerdict {
  bool valid = false;
  std::string reason;
};

/// Validates (entry point, file) pairs with one run of validate.py. Fails the test when
/// python3-jsonschema is missing or the script does not answer for every file.
std::map<std::string, SchemaVerdict> validateWithSchema(const std::vector<std::pair<std::string, fs::path>>& files,
                                                        const fs::path& workDir) {
  std::map<std::string, SchemaVerdict> verdicts;
  const auto probe = apbr::test::runCommand("'" + apbr::test::python() + "' -c 'import jsonschema'");
  if (probe.exitCode != 0) {
    ADD_FAILURE() << "python3-jsonschema is missing (" << apbr::test::python() << " -c 'import jsonschema' says: "
                  << probe.output << "); deploy/install-deps.sh installs it";
    return verdicts;
  }
  const fs::path manifest = workDir / "manifest.txt";
  std::string lines;
  for (const auto& [entry, path] : files) lines += entry + "\t" + path.string() + "\n";
  writeFile(manifest, lines);
  const auto result = apbr::test::runCommand("'" + apbr::test::python() + "' '" + (schemaDir() / "validate.py").string() +
                                       "' --manifest '" + manifest.string() + "'");
  if (result.exitCode != 0 && result.exitCode != 1) {
    ADD_FAILURE() << "validate.py failed (exit " << result.exitCode << "):\n" << result.output;
    return verdicts;
  }
  std::istringstream output(result.output);
  std::string line;
  while (std::getline(output, line)) {
    const auto tab = line.find('\t');
    if (tab == std::string::npos) continue;
    const auto tab2 = line.find('\t', tab + 1);
    const std::string verdict = line.substr(tab + 1, tab2 == std::string::npos ? std::string::npos : tab2 - tab - 1);
    verdicts[line.substr(0, tab)] = {verdict == "valid", tab2 == std::string::npos ? "" : line.substr(tab2 + 1)};
  }
  for (const auto& [entry, path] : files)
    if (!verdicts.contains(path.string())) ADD_FAILURE() << "validate.py said nothing about " << path << ":\n" << result.output;
  return verdicts;
}

/// The C++ verdict: nothing, or the error.
std::optional<ProtocolError> parseWithCpp(const std::string& entry, const std::string& text) {
  try {
    if (entry == "client_message") (void)parseClientMessage(text);
    else if (entry == "server_message") (void)parseServerMessage(text);
    else (void)parseFrameHeader(text);
  } catch (const ProtocolError& e) {
    return e;
  }
  return std::nullopt;
}

struct Example {
  fs::path path;
  std::string entry;
  bool valid = false;
  std::string code; // invalid ones: the error code the parser must answer
};

std::vector<Example> examples() {
  std::vector<Example> out;
  for (const auto& file : fs::directory_iterator(schemaDir() / "examples")) {
    const std::string name = file.path().filename().string();
    if (file.path().extension() != ".json") continue;
    Example example;
    example.path = file.path();
    std::vector<std::string> parts;
    std::istringstream split(name);
    for (std::string part; std::getline(split, part, '.');) parts.push_back(part);
    example.entry = parts.size() > 0 ? parts[0] : "";
    example.valid = parts.size() > 1 && parts[1] == "valid";
    if (!example.valid && parts.size() > 2) example.code = parts[2];
    out.push_back(example);
  }
  std::sort(out.begin(), out.end(), [](const Example& a, const Example& b) { return a.path < b.path; });
  return out;
}

TEST(Schema, ExamplesAreNamedForWhatTheyShow) {
  const auto all = examples();
  ASSERT_GT(all.size(), 50u);
  for (const auto& example : all) {
    SCOPED_TRACE(example.path.filename().string());
    EXPECT_TRUE(example.entry == "client_message" || example.entry == "server_message" || example.entry == "frame_header");
    const std::string kind = example.path.filename().string().substr(example.entry.size() + 1, 8);
    EXPECT_TRUE(example.valid || kind.starts_with("invalid.")) << "neither valid nor invalid";
    if (!example.valid) {
      EXPECT_TRUE(errorCodeFromName(example.code)) << "not an error code: " << example.code;
    }
  }
}

TEST(Schema, ExamplesAgreeWithTheParser) {
  apbr::test::TempDir work;
  const auto all = examples();
  std::vector<std::pair<std::string, fs::path>> files;
  for (const auto& example : all) files.emplace_back(example.entry, example.path);
  const auto schema = validateWithSchema(files, work.path());
  ASSERT_FALSE(::testing::Test::HasFailure());
  for (const auto& example : all) {
    SCOPED_TRACE(example.path.filename().string());
    const auto cpp = parseWithCpp(example.entry, readFile(example.path));
    const auto& verdict = schema.at(example.path.string());
    if (example.valid) {
      EXPECT_FALSE(cpp) << "C++ rejects a valid example: " << cpp->what();
      EXPECT_TRUE(verdict.valid) << "the schema rejects a valid example: " << verdict.reason;
    } else {
      ASSERT_TRUE(cpp) << "C++ accepts an invalid example";
      EXPECT_EQ(wireName(cpp->code()), example.code) << cpp->what();
      EXPECT_FALSE(verdict.valid) << "the schema accepts an invalid example";
    }
  }
}

TEST(Schema, ExamplesShowEveryMessageTypeAndEveryParserErrorCode) {
  std::set<std::size_t> client;
  std::set<std::size_t> server;
  std::set<std::string> codes;
  for (const auto& example : examples()) {
    const std::string text = readFile(example.path);
    if (!example.valid) codes.insert(example.code);
    else if (example.entry == "client_message") client.insert(parseClientMessage(text).payload.index());
    else if (example.entry == "server_message") server.insert(parseServerMessage(text).payload.index());
  }
  EXPECT_EQ(client.size(), std::variant_size_v<ClientPayload>);
  EXPECT_EQ(server.size(), std::variant_size_v<ServerPayload>);
  for (int c = 0; c <= static_cast<int>(ErrorCode::VersionMismatch); ++c)
    EXPECT_TRUE(codes.contains(std::string(wireName(static_cast<ErrorCode>(c))))) << wireName(static_cast<ErrorCode>(c));
}

TEST(Schema, AcceptsEverythingTheSerializerWrites) {
  apbr::test::TempDir work;
  std::vector<std::pair<std::string, fs::path>> files;
  std::map<std::string, std::string> texts;
  const auto add = [&](const std::string& entry, const std::string& text) {
    const fs::path path = work / (entry + "-" + std::to_string(files.size()) + ".json");
    writeFile(path, text);
    files.emplace_back(entry, path);
    texts[path.string()] = text;
  };
  for (const auto& message : test::sampleClientMessages()) add("client_message", serialize(message));
  for (const auto& message : test::sampleServerMessages()) add("server_message", serialize(message));
  for (const auto& header : test::sampleFrameHeaders()) add("frame_header", serialize(header));
  for (const auto& [path, verdict] : validateWithSchema(files, work.path()))
    EXPECT_TRUE(verdict.valid) << texts[path] << "\n" << verdict.reason;
}

TEST(Schema, AgreesWithTheParserOnMutatedMessages) {
  apbr::test::TempDir work;
  test::Mutator mutator(20261213);
  std::vector<std::pair<std::string, fs::path>> files;
  std::map<std::string, std::pair<std::string, std::string>> cases; // path -> entry, text
  const auto add = [&](const std::string& entry, const std::string& seed, int count) {
    for (int i = 0; i < count; ++i) {
      const fs::path path = work / (entry + "-" + std::to_string(files.size()) + ".json");
      const std::string text = mutator.mutateStructure(seed);
      writeFile(path, text);
      files.emplace_back(entry, path);
      cases[path.string()] = {entry, text};
    }
  };
  const auto clients = test::sampleClientMessages();
  for (const auto& message : clients) add("client_message", serialize(message), 1200 / static_cast<int>(clients.size()));
  const auto servers = test::sampleServerMessages();
  for (const auto& message : servers) add("server_message", serialize(message), 600 / static_cast<int>(servers.size()));
  for (const auto& header : test::sampleFrameHeaders()) add("frame_header", serialize(header), 100);

  int accepted = 0;
  int disagreements = 0;
  for (const auto& [path, verdict] : validateWithSchema(files, work.path())) {
    const auto& [entry, text] = cases[path];
    const auto cpp = parseWithCpp(entry, text);
    accepted += cpp ? 0 : 1;
    if (cpp.has_value() == verdict.valid && ++disagreements <= 10)
      ADD_FAILURE() << entry << ": " << text << "\n  C++: " << (cpp ? cpp->what() : "valid")
                    << "\n  schema: " << (verdict.valid ? "valid" : verdict.reason);
  }
  EXPECT_EQ(disagreements, 0);
  EXPECT_GT(accepted, 100) << "the mutations hardly ever keep a message valid: they probe only one side";
}

/// The wire names of every alternative of a variant of messages.
template <class Variant>
std::set<std::string> alternativeNames() {
  return []<std::size_t... I>(std::index_sequence<I...>) {
    return std::set<std::string>{std::string(wireName(Variant(std::in_place_index<I>)))...};
  }(std::make_index_sequence<std::variant_size_v<Variant>>{});
}

std::set<std::string> oneOfTypeNames(const nlohmann::json& schema, const std::string& def) {
  std::set<std::string> names;
  for (const auto& branch : schema["$defs"][def]["oneOf"]) {
    // A branch names its type inline (script commands: a $ref to the shared fields plus
    // "type"), or is a $ref to a message that does.
    const bool typed = branch.contains("properties");
    const nlohmann::json& target =
        typed ? branch : schema["$defs"][branch["$ref"].get<std::string>().substr(std::string("#/$defs/").size())];
    names.insert(target["properties"]["type"]["const"].get<std::string>());
  }
  return names;
}

TEST(Schema, ListsTheSameMessageTypesAndErrorCodes) {
  const auto schema = nlohmann::json::parse(readFile(schemaDir() / "protocol.schema.json"));
  EXPECT_EQ(oneOfTypeNames(schema, "client_message"), alternativeNames<ClientPayload>());
  EXPECT_EQ(oneOfTypeNames(schema, "server_message"), alternativeNames<ServerPayload>());
  EXPECT_EQ(oneOfTypeNames(schema, "script_command"), alternativeNames<ScriptCommand>());
  std::vector<std::string> codes;
  for (const ErrorCode code : allErrorCodes()) codes.emplace_back(wireName(code));
  EXPECT_EQ(schema["$defs"]["error_code"]["enum"].get<std::vector<std::string>>(), codes);
  EXPECT_EQ(schema["$defs"]["hello"]["properties"]["protocol"]["const"].get<int>(), kProtocolVersion);
}

TEST(Spec, ReadmeListsEveryErrorCodeAndMessageType) {
  const std::string readme = readFile(apbr::test::sourceDir() / "protocol" / "README.md");
  for (const ErrorCode code : allErrorCodes())
    EXPECT_NE(readme.find("| `" + std::string(wireName(code)) + "`"), std::string::npos) << wireName(code);
  for (const auto& names : {alternativeNames<ClientPayload>(), alternativeNames<ServerPayload>()})
    for (const auto& name : names) EXPECT_NE(readme.find("`" + name + "`"), std::string::npos) << name;
}

} // namespace
} // namespace apbr::protocol
