// apbr convert --out STORE [--field NAME] INPUT... [--field NAME INPUT...] [options]
// Each --field starts a group of inputs that become one field; several inputs in a group (or a
// 4-D input) become time steps.
#include "cli_support.hpp"

#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/importers.hpp"

#include <array>
#include <cstdio>
#include <sstream>
#include <memory>

namespace apbr::cli {

namespace {
struct ConvertOptions {
  std::string out;
  std::string rawDims, rawType, rawSpacing, rawEndian = "little";
  std::int64_t rawSkip = 0;
  std::vector<std::string> meshes;
  std::string compressor = "lz4";
  bool checksums = true;
  std::int64_t brickSize = 64;
  std::string nonUniform = "resample";
  std::optional<double> missingValue;
  std::string name;
  int threads = 0;
  int levels = 0;
  std::vector<std::string> axisPositions;
};

// "z:0,10,20,30" -> axis 2 and its sample positions.
void parseAxisPositions(const std::string& text, std::array<std::vector<double>, 3>& out) {
  const auto colon = text.find(':');
  const std::string axis = text.substr(0, colon);
  const int a = axis == "x" ? 0 : axis == "y" ? 1 : axis == "z" ? 2 : -1;
  if (colon == std::string::npos || a < 0)
    throw renderer::RequestError("--axis-positions: expected AXIS:P0,P1,... with AXIS x, y or z, got '" + text + "'");
  out[a] = parseNumbers(text.substr(colon + 1), "--axis-positions");
}

glm::dvec3 parseSpacing(const std::string& text) {
  const auto v = parseNumbers(text, "--raw-spacing");
  if (v.size() != 3 || !(v[0] > 0 && v[1] > 0 && v[2] > 0))
    throw renderer::RequestError("--raw-spacing: expected three positive numbers X,Y,Z");
  return {v[0], v[1], v[2]};
}
} // namespace

Command convertCommand() {
  return [](CLI::App& app) -> std::function<void()> {
    auto* sub = app.add_subcommand("convert", "Convert raw, NRRD, NIfTI-1, HDF5 inputs into a dataset store");
    sub->allow_extras(); // the --field groups and inputs, kept in order
    sub->footer("Inputs: FILE.raw (with --raw-*), FILE.nrrd|.nhdr, FILE.nii|.nii.gz, FILE.h5:/path/in/file.\n"
                "Use --field NAME before a group of inputs to name the field; inputs of one group are time steps.");
    auto o = std::make_shared<ConvertOptions>();
    sub->add_option("--out", o->out, "Store to create (must not exist)")->required();
    sub->add_option("--raw-dims", o->rawDims, "Raw input: X,Y,Z");
    sub->add_option("--raw-type", o->rawType, "Raw input: element type (uint8, int16, uint16, float32, ...)");
    sub->add_option("--raw-spacing", o->rawSpacing, "Raw input: spacing X,Y,Z");
    sub->add_option("--raw-endian", o->rawEndian, "Raw input: byte order")->check(CLI::IsMember({"little", "big"}));
    sub->add_option("--raw-skip", o->rawSkip, "Raw input: header bytes to skip")->check(CLI::NonNegativeNumber);
    sub->add_option("--mesh", o->meshes, "Triangle mesh (OBJ, PLY, STL) to store with the dataset");
    sub->add_option("--compressor", o->compressor, "Brick compression")->check(CLI::IsMember({"none", "lz4", "zstd"}));
    sub->add_option("--checksums", o->checksums, "A CRC-32 behind every brick, checked on every read (true/false)");
    sub->add_option("--brick-size", o->brickSize, "Brick edge in voxels")->check(CLI::Range(8, 256));
    sub->add_option("--non-uniform", o->nonUniform, "A non-uniform axis is resampled or rejected")
        ->check(CLI::IsMember({"resample", "reject"}));
    sub->add_option("--missing-value", o->missingValue, "Input value that marks missing voxels");
    sub->add_option("--name", o->name, "Dataset name (default: the store's folder name)");
    sub->add_option("--threads", o->threads, "Compression threads (0: all cores)")->check(CLI::Range(0, 1024));
    sub->add_option("--levels", o->levels, "Levels of detail (0: the full pyramid, 1: full resolution only)")
        ->check(CLI::Range(0, 64));
    sub->add_option("--axis-positions", o->axisPositions,
                    "Sample positions of a non-uniform axis the header cannot state, e.g. z:0,10,20,30,50");
    return [=] {
      if (!sub->parsed()) return;
      renderer::ImportRequest request;
      request.out = o->out;
      // Group the remaining arguments: "--field NAME" opens a group; anything else is an input.
      const auto rest = sub->remaining();
      for (std::size_t i = 0; i < rest.size(); ++i) {
        if (rest[i] == "--field") {
          if (i + 1 >= rest.size()) throw renderer::RequestError("--field needs a name");
          request.fields.push_back({rest[++i], {}});
        } else if (rest[i].rfind("--", 0) == 0) {
          throw renderer::RequestError("unknown option " + rest[i] + " (see apbr convert --help)");
        } else {
          if (request.fields.empty()) request.fields.push_back({"", {}});
          request.fields.back().inputs.push_back(rest[i]);
        }
      }
      if (request.fields.empty()) throw renderer::RequestError("no input files given");
      for (const auto& field : request.fields)
        if (field.inputs.empty()) throw renderer::RequestError("--field " + field.name + " has no input files");
      if (!o->rawDims.empty() || !o->rawType.empty()) {
        if (o->rawDims.empty() || o->rawType.empty())
          throw renderer::RequestError("raw input needs both --raw-dims and --raw-type");
        renderer::RawLayout raw;
        raw.dims = parseDims(o->rawDims, "--raw-dims");
        raw.type = o->rawType;
        if (!o->rawSpacing.empty()) raw.spacing = parseSpacing(o->rawSpacing);
        raw.bigEndian = o->rawEndian == "big";
        raw.headerBytes = o->rawSkip;
        request.raw = raw;
      }
      request.meshes = o->meshes;
      request.brickSize = o->brickSize;
      request.write.compressor = renderer::parseCompressorName(o->compressor);
      request.write.checksums = o->checksums;
      request.write.threads = o->threads;
      request.write.levels = o->levels;
      request.nonUniform = o->nonUniform == "reject" ? renderer::NonUniformAxis::Reject : renderer::NonUniformAxis::Resample;
      request.missingValue = o->missingValue;
      request.name = o->name;
      for (const auto& spec : o->axisPositions) parseAxisPositions(spec, request.axisPositions);
      Progress progress("converting");
      request.write.progress = [&progress](std::int64_t done, std::int64_t total) { progress.update(done, total); };
      const auto report = renderer::importDataset(request);
      for (const auto& note : report.notes) std::fprintf(stderr, "note: %s\n", note.c_str());
      std::fprintf(stderr, "converted %.1f MB in %.2f s (%.1f MB/s)\n", report.inputBytes / 1e6, report.seconds,
                   report.seconds > 0 ? report.inputBytes / 1e6 / report.seconds : 0.0);
      std::printf("%s\n", o->out.c_str());
    };
  };
}

} // namespace apbr::cli
