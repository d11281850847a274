#include "particles/generation_plan.hpp"

#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/render_limits.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <string>

namespace apbr::renderer {

ScalarQuantisation particleScalarQuantisation(const BrickSource& source, std::int64_t step, const FieldLayer& layer) {
  const BrickGrid grid = source.info().brickGrid();
  double lo = std::numeric_limits<double>::infinity(), hi = -lo;
  auto include = [&](double v) {
    if (std::isinf(v)) v = v > 0.0 ? layer.tf.valueHigh() : layer.tf.valueLow(); // as sampled (see interpolate)
    lo = std::min(lo, v);
    hi = std::max(hi, v);
  };
  for (std::int64_t b = 0; b < grid.count(); ++b) {
    const BrickRange r = source.brickRange(layer.field, step, grid.fromLinear(b));
    if (r.allMissing()) continue;
    include(r.min);
    include(r.max);
  }
  ScalarQuantisation q;
  if (!(lo <= hi)) return q; // no data at all: nothing will be generated
  q.low = static_cast<float>(lo);
  const double span = static_cast<double>(static_cast<float>(hi)) - q.low;
  q.scale = span > 0.0 ? static_cast<float>(65535.0 / span) : 0.0f;
  return q;
}

namespace particles {

GenerationPlan makeGenerationPlan(const BrickSource& source, std::int64_t step, const std::vector<FieldLayer>& layers,
                                  const BrickOccupancy& occupancy, double radius, std::int64_t maxPerCell,
                                  std::int64_t maxParticles) {
  const DatasetInfo& info = source.info();
  if (!(radius > 0.0) || !std::isfinite(radius)) throw RequestError("particle radius must be positive and finite");
  if (step < 0 || step >= info.stepCount()) throw RequestError("step " + std::to_string(step) + " is out of range");
  if (layers.size() > kMaxFieldLayers)
    throw RequestError("at most " + std::to_string(kMaxFieldLayers) + " field layers");
  GenerationPlan plan;
  plan.dims = info.grid.dims;
  plan.brickGrid = info.brickGrid();
  plan.level = source.presentedLevel();
  plan.boxHigh = glm::vec3(info.grid.indexBoxMax());
  const std::int64_t brickCells = plan.brickGrid.brickSize * plan.brickGrid.brickSize * plan.brickGrid.brickSize;
  // The GPU generator counts a batch's kept particles in 32 bits (at least one brick per batch)
  // and builds the 64-bit cell index from a 32-bit y-z product.
  if (maxPerCell < 1 || maxPerCell > (std::int64_t{1} << 27) || maxPerCell * brickCells >= (std::int64_t{1} << 32))
    throw RequestError("particles per cell must be 1.." + std::to_string(std::min<std::int64_t>(
                                                               std::int64_t{1} << 27, ((std::int64_t{1} << 32) - 1) / brickCells)) +
                       " for bricks of " + std::to_string(plan.brickGrid.brickSize) + "^3");
  // Particle indices are 32-bit on the GPU, with the top value meaning "no particle".
  if (maxParticles < 1 || maxParticles > (std::int64_t{1} << 31))
    throw RequestError("particles per set must be 1..2^31");
  if (plan.dims[1] * plan.dims[2] >= (std::int64_t{1} << 32)) throw RequestError("grid too large for particle generation");
  if (!(occupancy.grid().dims == plan.brickGrid.dims && occupancy.grid().brickSize == plan.brickGrid.brickSize))
    throw InvariantError("particle generation: the occupancy belongs to another grid");
  plan.maxPerCell = static_cast<std::uint32_t>(maxPerCell);
  plan.maxCandidates = static_cast<std::uint32_t>(kCandidatesPerKept * maxPerCell);
  plan.maxParticles = maxParticles;
  plan.meanScale = static_cast<float>(info.grid.cellVolume() / (3.14159265358979323846 * radius * radius));
  const glm::dmat4 worldFromIndex = info.grid.worldFromIndex();
  plan.worldFromIndex = glm::mat4(worldFromIndex);
  // f_world(x) = f_index(M^-1 x) => grad_world = M^-T grad_index, as the reference.
  plan.gradientToWorld = glm::mat3(glm::transpose(glm::inverse(glm::dmat3(worldFromIndex))));
  for (std::size_t l = 0; l < layers.size(); ++l) {
    const FieldLayer& layer = layers[l];
    if (layer.field >= info.fields.size())
      throw RequestError("field layer names field " + std::to_string(layer.field) + ", which the dataset lacks");
    LayerPlan lp;
    lp.field = layer.field;
    lp.tf = &layer.tf;
    lp.quantisation = particleScalarQuantisation(source, step, layer);
    lp.infLow = static_cast<float>(layer.tf.valueLow());
    lp.infHigh = static_cast<float>(layer.tf.valueHigh());
    lp.missingValue = info.fields[layer.field].missingValue;
    for (std::int64_t b = 0; b < plan.brickGrid.count(); ++b) {
      const Index3 brick = plan.brickGrid.fromLinear(b);
      if (occupancy.occupied(l, brick)) lp.bricks.push_back(brick);
    }
    plan.layers.push_back(std::move(lp));
  }
  return plan;
}

void loadPaddedBrick(BrickCache& cache, std::int64_t step, const GenerationPlan& plan, const LayerPlan& layer,
                     const Index3& brick, float* out) {
  const std::int64_t size = plan.brickGrid.brickSize;
  const std::int64_t edge = plan.paddedEdge();
  const Index3 begin = plan.brickGrid.voxelBegin(brick);
  const Index3 counts = plan.brickGrid.counts();
  // The bricks a padded brick reads: its own and its neighbours (more for bricks under 2 voxels),
  // fetched once each and held while the rows are copied.
  std::vector<std::pair<std::int64_t, std::shared_ptr<const BrickData>>> held;
  auto fetch = [&](const Index3& b) -> const BrickData& {
    const std::int64_t key = plan.brickGrid.linear(b);
    for (const auto& [k, data] : held)
      if (k == key) return *data;
    std::shared_ptr<const BrickData> data = cache.get(BrickKey{layer.field, step, b});
    if (!data || data->edge() != size)
      throw DataError("brick (" + std::to_string(b[0]) + ", " + std::to_string(b[1]) + ", " + std::to_string(b[2]) +
                      ") of field " + std::to_string(layer.field) + " has the wrong size");
    held.emplace_back(key, std::move(data));
    return *held.back().second;
  };
  auto clampVoxel = [&](std::int64_t v, int axis) { return std::clamp<std::int64_t>(v, 0, plan.dims[axis] - 1); };
  const float nan = std::numeric_limits<float>::quiet_NaN();
  std::size_t i = 0;
  for (std::int64_t z = 0; z < edge; ++z) {
    const std::int64_t gz = clampVoxel(begin[2] - kPadding + z, 2);
    for (std::int64_t y = 0; y < edge; ++y) {
      const std::int64_t gy = clampVoxel(begin[1] - kPadding + y, 1);
      const BrickData* data = nullptr;
      std::int64_t dataBx = -1;
      for (std::int64_t x = 0; x < edge; ++x, ++i) {
        const std::int64_t gx = clampVoxel(begin[0] - kPadding + x, 0);
        const Index3 b{gx / size, gy / size, gz / size};
        if (b[0] != dataBx) {
          APBR_CHECK(b[0] < counts[0] && b[1] < counts[1] && b[2] < counts[2], "padded voxel outside the brick grid");
          data = &fetch(b);
          dataBx = b[0];
        }
        const double v = data->value(gx - b[0] * size, gy - b[1] * size, gz - b[2] * size);
        if (std::isnan(v) || (layer.missingValue && v == *layer.missingValue)) out[i] = nan;
        else if (std::isinf(v)) out[i] = v > 0.0 ? layer.infHigh : layer.infLow;
        else out[i] = static_cast<float>(v);
      }
    }
  }
}

} // namespace particles
} // namespace apbr::renderer
