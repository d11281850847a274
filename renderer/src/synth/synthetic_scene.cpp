#include "apbr/renderer/synthetic_scene.hpp"

#include "apbr/renderer/errors.hpp"
#include "synth/scene_model.hpp"
#include "synth/slab_generator.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <sstream>
#include <thread>

namespace apbr::renderer {

namespace {

using synth::ObjectKind;
using synth::SceneModel;

template <typename T> void requireRange(const char* option, T value, T low, T high, const char* what = "") {
  // Written as a negated conjunction so NaN fails it too.
  if (!(value >= low && value <= high)) {
    std::ostringstream message;
    message << "synth option '" << option << "' must be " << low << ".." << high << what << " (got " << value << ")";
    throw RequestError(message.str());
  }
}

SceneObjectState stateOf(const SceneModel& model, ObjectKind kind, std::size_t index, double step) {
  const std::span<const synth::PlacedObject> objects = model.objects(kind);
  if (index >= objects.size())
    throw RequestError("no " + std::string(kind == ObjectKind::RedCell ? "red cell" : "platelet") + " " +
                       std::to_string(index) + " (the scene has " + std::to_string(objects.size()) + ")");
  const synth::ObjectPose p = model.pose(kind, objects[index], step);
  SceneObjectState state;
  state.centre = p.centre;
  state.axis = p.axis;
  state.radialDistance = objects[index].radius;
  state.axialSpeed = p.axialSpeed;
  state.shearRate = p.shearRate;
  state.tumbleRate = p.tumbleRate;
  state.deformation = p.deformation;
  return state;
}

} // namespace

void validateSynthOptions(const SynthOptions& options) {
  for (std::int64_t n : options.dims) {
    if (n < 8 || n > 4096) {
      throw RequestError("synth option 'dims' must be 8..4096 voxels per axis (got " + std::to_string(options.dims[0]) +
                         "," + std::to_string(options.dims[1]) + "," + std::to_string(options.dims[2]) + ")");
    }
  }
  requireRange<std::int64_t>("steps", options.steps, 1, 1000);
  if (options.seed < 0) throw RequestError("synth option 'seed' must be >= 0 (got " + std::to_string(options.seed) + ")");
  requireRange("threads", options.threads, 0, 1024, " (0: hardware concurrency)");
  requireRange("haematocrit", options.haematocrit, 0.0, 0.45);
  requireRange("flowSpeed", options.flowSpeed, 0.0, 64.0, " voxels per step");
  requireRange("spacing", options.spacing, 0.01, 100.0, " um");
  requireRange("plateletsPerRedCell", options.plateletsPerRedCell, 0.0, 1.0);
  requireRange("deformability", options.deformability, 0.0, 1000.0, " steps");
  if (!(options.stepSeconds > 0.0 && std::isfinite(options.stepSeconds)))
    throw RequestError("synth option 'stepSeconds' must be positive and finite");
  requireRange<std::int64_t>("brickSize", options.brickSize, 8, 512);
  if (options.name.empty()) throw RequestError("synth option 'name' must not be empty");
}

SyntheticScene::SyntheticScene(SynthOptions options) {
  validateSynthOptions(options);
  model_ = std::make_shared<const SceneModel>(options);
}

SyntheticScene::~SyntheticScene() = default;

const SynthOptions& SyntheticScene::options() const { return model_->options(); }

GridGeometry SyntheticScene::grid() const {
  GridGeometry g;
  g.dims = options().dims;
  g.spacing = glm::dvec3(options().spacing);
  g.origin = glm::dvec3(0.0);
  return g;
}

DatasetInfo SyntheticScene::datasetInfo() const {
  const SynthOptions& o = options();
  DatasetInfo info;
  info.name = o.name;
  std::ostringstream description;
  description << "Synthetic blood flow (apbr synth, seed " << o.seed << "): " << redCellCount()
              << " Evans-Fung red cells (haematocrit " << placedHaematocrit() << ") and " << plateletCount()
              << " platelets in a straight vessel of radius " << vesselRadius()
              << " um along x; Poiseuille flow, periodic in x, " << o.flowSpeed
              << " voxels per step on the axis. Lengths in um, time in s. Fields are occupancy x 255.";
  info.description = description.str();
  info.grid = grid();
  FieldInfo rbc;
  rbc.name = "rbc";
  rbc.type = ScalarType::UInt8;
  rbc.valueMin = 0.0;
  rbc.valueMax = 255.0;
  rbc.units = "occupancy/255";
  FieldInfo platelet = rbc;
  platelet.name = "platelet";
  info.fields = {rbc, platelet}; // order matches SceneField
  info.timeValues.clear();
  for (std::int64_t t = 0; t < o.steps; ++t) info.timeValues.push_back(static_cast<double>(t) * o.stepSeconds);
  info.brickSize = o.brickSize;
  const TriangleMesh wall = vesselWall();
  info.meshes = {MeshInfo{wall.name, wall.colour, wall.opacity}};
  return info;
}

double SyntheticScene::vesselRadius() const { return model_->vesselRadius(); }
glm::dvec2 SyntheticScene::vesselAxis() const { return model_->axis(); }
double SyntheticScene::axialSpeed(double radialDistance) const { return model_->axialSpeed(radialDistance); }
double SyntheticScene::lumenVolume() const { return model_->lumenVolume(); }
std::size_t SyntheticScene::redCellCount() const { return model_->objects(ObjectKind::RedCell).size(); }
std::size_t SyntheticScene::targetRedCellCount() const { return model_->targetRedCells(); }
std::size_t SyntheticScene::plateletCount() const { return model_->objects(ObjectKind::Platelet).size(); }
double SyntheticScene::redCellVolume() const { return model_->redCellVolume(); }

double SyntheticScene::placedHaematocrit() const {
  return static_cast<double>(redCellCount()) * redCellVolume() / lumenVolume();
}

SceneObjectState SyntheticScene::redCell(std::size_t index, double step) const {
  return stateOf(*model_, ObjectKind::RedCell, index, step);
}

SceneObjectState SyntheticScene::platelet(std::size_t index, double step) const {
  return stateOf(*model_, ObjectKind::Platelet, index, step);
}

TriangleMesh SyntheticScene::vesselWall() const {
  TriangleMesh mesh;
  mesh.name = "vessel_wall";
  // A muted vessel red, mostly transparent so the cells inside show through.
  mesh.colour = {0.85f, 0.45f, 0.4f};
  mesh.opacity = 0.3f;

  const double s = options().spacing;
  const double radius = vesselRadius();
  const glm::dvec2 axis = vesselAxis();
  // About two voxels of arc per segment (a cylinder is exact along x, so only the circle needs
  // resolving), within bounds that keep small grids round and large ones small; segments along x
  // about four arcs long, so triangles stay well shaped for rasterizers and ray tracers.
  const double circumference = 2.0 * std::numbers::pi * radius;
  const auto around = static_cast<std::uint32_t>(std::clamp(std::round(circumference / (2.0 * s)), 32.0, 256.0));
  const double arc = circumference / around;
  const double startX = -0.5 * s;
  const double length = s * static_cast<double>(options().dims[0]);
  const auto along = static_cast<std::uint32_t>(std::clamp(std::ceil(length / (4.0 * arc)), 1.0, 4096.0));

  mesh.positions.reserve(static_cast<std::size_t>(around) * (along + 1));
  for (std::uint32_t ring = 0; ring <= along; ++ring) {
    const double x = startX + length * ring / along;
    for (std::uint32_t k = 0; k < around; ++k) {
      const double a = 2.0 * std::numbers::pi * k / around;
      mesh.positions.emplace_back(static_cast<float>(x), static_cast<float>(axis.x + radius * std::cos(a)),
                                  static_cast<float>(axis.y + radius * std::sin(a)));
    }
  }
  // Quad (k, ring) -> two triangles. With e_theta = e_x x e_r, the edge k -> k + 1 runs along
  // +e_theta and ring -> ring + 1 along +e_x, so (k, k+1, k+1 above) has normal e_theta x e_x = e_r.
  mesh.triangles.reserve(2 * static_cast<std::size_t>(around) * along);
  for (std::uint32_t ring = 0; ring < along; ++ring) {
    for (std::uint32_t k = 0; k < around; ++k) {
      const std::uint32_t next = (k + 1) % around;
      const std::uint32_t a = ring * around + k;
      const std::uint32_t b = ring * around + next;
      const std::uint32_t c = (ring + 1) * around + next;
      const std::uint32_t d = (ring + 1) * around + k;
      mesh.triangles.emplace_back(a, b, c);
      mesh.triangles.emplace_back(a, c, d);
    }
  }
  return mesh;
}

std::unique_ptr<SlabReader> SyntheticScene::slabReader(SceneField field, std::int64_t step) const {
  if (step < 0 || step >= options().steps)
    throw RequestError("step " + std::to_string(step) + " is outside the scene's 0.." +
                       std::to_string(options().steps - 1));
  int threads = options().threads;
  if (threads == 0) threads = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  const ObjectKind kind = field == SceneField::RedCells ? ObjectKind::RedCell : ObjectKind::Platelet;
  return synth::makeSceneSlabReader(model_, kind, step, threads);
}

} // namespace apbr::renderer
