// importDataset: inputs -> one store (the logic behind `apbr convert`).
#include "apbr/renderer/importers.hpp"

#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/mesh.hpp"
#include "io/byte_stream.hpp"
#include "io/volume_base.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <sstream>

namespace apbr::renderer {

namespace {

// The default field name: the input's file name without its extensions (ch2.nii.gz -> ch2), or
// the dataset's last path component for FILE.h5:/a/b.
std::string defaultFieldName(const std::string& input) {
  const auto split = input.find(":/");
  std::string name;
  if (split != std::string::npos && !std::filesystem::exists(input)) {
    name = input.substr(input.find_last_of('/') + 1);
  } else {
    name = std::filesystem::path(input).filename().string();
    for (const char* ext : {".gz", ".nii", ".nrrd", ".nhdr", ".raw", ".h5", ".hdf5"}) {
      const std::string e = ext;
      if (name.size() > e.size() && name.compare(name.size() - e.size(), e.size(), e) == 0)
        name.resize(name.size() - e.size());
    }
    const auto dot = name.find('.');
    if (dot != std::string::npos && dot > 0) name.resize(dot); // quarter.1 -> quarter
  }
  // A field name is a directory in the store: keep it to safe characters.
  for (char& c : name)
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-' || c == '.')) c = '_';
  if (name.empty() || name[0] == '.') name = "field" + name;
  return name;
}

// For a field made of several inputs (steps), their common stem without the step numbering:
// ocean_temp_t00 ... ocean_temp_t11 -> ocean_temp.
std::string defaultFieldName(const std::vector<std::string>& inputs) {
  std::string name = defaultFieldName(inputs.front());
  if (inputs.size() == 1) return name;
  for (const auto& input : inputs) {
    const std::string other = defaultFieldName(input);
    std::size_t n = 0;
    while (n < name.size() && n < other.size() && name[n] == other[n]) ++n;
    name.resize(n);
  }
  auto isNumbering = [](char c) { return std::isdigit(static_cast<unsigned char>(c)) || c == '_' || c == '-' || c == '.'; };
  while (!name.empty() && isNumbering(name.back())) name.pop_back();
  if (name.size() > 2 && (name.ends_with("_t") || name.ends_with("-t"))) name.resize(name.size() - 2);
  return name.empty() ? defaultFieldName(inputs.front()) : name;
}

std::string spacingText(const glm::dvec3& s) {
  std::ostringstream text;
  text << s.x << " x " << s.y << " x " << s.z;
  return text.str();
}

std::string dimsText(const Index3& d) {
  return std::to_string(d[0]) + "x" + std::to_string(d[1]) + "x" + std::to_string(d[2]);
}

void validate(const ImportRequest& request) {
  if (request.out.empty()) throw RequestError("no output store given (--out)");
  std::error_code error;
  if (std::filesystem::exists(request.out, error))
    throw RequestError("store '" + request.out.string() + "' already exists; not overwriting it");
  if (request.fields.empty()) throw RequestError("no input files given");
  for (const auto& field : request.fields)
    if (field.inputs.empty())
      throw RequestError("field '" + field.name + "' has no input files");
  if (request.brickSize < 1) throw RequestError("brick size must be positive");
}

} // namespace

ImportReport importDataset(const ImportRequest& request) {
  const auto start = std::chrono::steady_clock::now();
  validate(request);
  ImportReport report;

  ReadOptions options;
  options.raw = request.raw;
  options.nonUniform = request.nonUniform;
  options.missingValue = request.missingValue;
  options.axisPositions = request.axisPositions;

  // Open everything (headers only) and load the meshes before writing anything, so that a bad
  // input fails fast; a failure later still leaves nothing behind (ZarrStoreWriter).
  std::vector<std::unique_ptr<InputVolume>> volumes;
  std::vector<std::string> names;
  for (const auto& field : request.fields) {
    volumes.push_back(openInputSeries(field.inputs, options));
    const std::string name = field.name.empty() ? defaultFieldName(field.inputs) : field.name;
    if (std::find(names.begin(), names.end(), name) != names.end())
      throw RequestError("two fields are named '" + name + "'; name them with --field NAME");
    names.push_back(name);
  }
  const VolumeDescription& first = volumes.front()->description();
  for (std::size_t f = 1; f < volumes.size(); ++f) {
    const VolumeDescription& d = volumes[f]->description();
    const std::string both = "field '" + names[f] + "' (" + d.source + ") and field '" + names[0] + "' (" + first.source + ")";
    if (d.grid.dims != first.grid.dims)
      throw DataError(both + " have different grids: " + dimsText(d.grid.dims) + " and " + dimsText(first.grid.dims) +
                      " voxels (fields of one dataset share one grid)");
    if (!io::sameSpacing(d.grid.spacing, first.grid.spacing))
      throw DataError(both + " have different spacings: " + spacingText(d.grid.spacing) + " and " +
                      spacingText(first.grid.spacing));
    if (d.stepCount() != first.stepCount())
      throw DataError(both + " have different step counts: " + std::to_string(d.stepCount()) + " and " +
                      std::to_string(first.stepCount()));
    if (!io::samePlacement(d.grid, first.grid))
      report.notes.push_back(both + " are placed differently in the world; field '" + names[0] + "''s placement is used");
  }

  std::vector<TriangleMesh> meshes;
  for (const auto& path : request.meshes) {
    TriangleMesh mesh = loadMeshFile(path);
    mesh.colour = glm::vec3(0.9f, 0.8f, 0.7f);
    mesh.opacity = 0.4f;
    report.inputBytes += io::fileSize(path);
    report.notes.push_back(path + ": mesh '" + mesh.name + "' with " + std::to_string(mesh.positions.size()) +
                           " vertices and " + std::to_string(mesh.triangles.size()) + " triangles");
    meshes.push_back(std::move(mesh));
  }

  DatasetInfo info;
  info.name = request.name.empty() ? request.out.filename().replace_extension().string() : request.name;
  if (info.name.empty()) info.name = request.out.parent_path().filename().replace_extension().string(); // "out.zarr/"
  info.grid = first.grid;
  info.timeValues = first.timeValues;
  info.brickSize = request.brickSize;
  std::string sources;
  for (std::size_t f = 0; f < volumes.size(); ++f) {
    const VolumeDescription& d = volumes[f]->description();
    FieldInfo field;
    field.name = names[f];
    field.type = d.type;
    field.missingValue = d.missingValue;
    info.fields.push_back(field);
    sources += (f ? ", " : "") + d.source;
    report.inputBytes += d.fileBytes;
    report.voxelBytes += d.voxelBytes;
    report.notes.insert(report.notes.end(), d.notes.begin(), d.notes.end());
  }
  info.description = "imported from " + sources;

  ZarrStoreWriter writer(request.out, info, request.write);
  for (std::size_t f = 0; f < volumes.size(); ++f)
    for (std::int64_t step = 0; step < info.stepCount(); ++step) {
      const auto reader = volumes[f]->openStep(step);
      writer.writeStep(f, step, *reader);
    }
  for (const auto& mesh : meshes) writer.addMesh(mesh);
  writer.commit();

  for (const auto& volume : volumes) {
    const auto notes = volume->readingNotes();
    report.notes.insert(report.notes.end(), notes.begin(), notes.end());
  }
  report.info = ZarrStore(request.out).info();
  for (std::size_t f = 0; f < report.info.fields.size(); ++f) {
    const FieldInfo& field = report.info.fields[f];
    std::ostringstream text;
    text << "field '" << field.name << "': " << scalarTypeName(field.type) << ", values " << field.valueMin << " to "
         << field.valueMax << ", " << dimsText(report.info.grid.dims) << " voxels, spacing "
         << spacingText(report.info.grid.spacing) << ", " << report.info.stepCount() << " step"
         << (report.info.stepCount() == 1 ? "" : "s");
    report.notes.push_back(text.str());
  }
  report.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return report;
}

} // namespace apbr::renderer
