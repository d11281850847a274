#include "gl/opbr_generator.hpp"

#include "core/parallel.hpp"

#include "apbr/renderer/errors.hpp"
#include "gl/shader_shared.hpp"
#include "gl/shader_sources.hpp"

#include <glm/gtc/type_ptr.hpp>

#include <algorithm>
#include <atomic>
#include <exception>
#include <mutex>
#include <optional>
#include <string>
#include <thread>

namespace apbr::renderer::gl {

namespace {

using particles::GenerationPlan;

/// A batch holds at most this many cells: 64 MB of counts, and at most 16384 scan blocks, which
/// the single-invocation block scan (opbr_scan.comp mode 1) runs through in microseconds.
constexpr std::int64_t kMaxBatchCells = std::int64_t{1} << 24;
static_assert(kMaxBatchCells / kScanBlock <= 16384);
/// Staged bricks stay within 1 GiB: GL guarantees SSBOs of only 128 MiB (drivers allow GiBs,
/// not always more), and a quarter of the budget is the other bound.
constexpr std::int64_t kMaxStagingBytes = std::int64_t{1} << 30;

/// The generators' shared constants, handed to the shaders so that they have one source.
std::string generationDefines() {
  return "#define OPBR_PADDING " + std::to_string(particles::kPadding) + "\n#define OPBR_PTRS_MIN_MEAN " +
         std::to_string(particles::kPtrsMinMean) + "\n#define OPBR_INVERSION_LIMIT " +
         std::to_string(particles::kInversionLimit) + "\n#define OPBR_PTRS_TRIES " + std::to_string(particles::kPtrsTries) +
         "\n";
}

GLint location(GLuint program, const char* name) { return glGetUniformLocation(program, name); }

/// Scan blocks, and work groups of opbr_generate.comp, for `cells` cells.
std::int64_t scanBlocks(std::int64_t cells) { return (cells + kScanBlock - 1) / kScanBlock; }
std::int64_t generateGroups(std::int64_t cells) { return (cells + kGenerateGroupSize - 1) / kGenerateGroupSize; }

} // namespace

SetLayout SetLayout::of(const ParticleSet& set) {
  SetLayout layout;
  layout.count = static_cast<std::int64_t>(set.particles.size());
  layout.layerBegin = set.layerBegin;
  layout.quantisation = set.quantisation;
  layout.candidates = set.candidates;
  layout.cappedCells = set.cappedCells;
  layout.capReached = set.capReached;
  return layout;
}

void ParticleBuffer::reserve(GpuMemoryAccount& account, std::int64_t particles, std::int64_t keep, std::int64_t most) {
  if (particles <= capacity_ && buffer_) return;
  const std::int64_t grown = std::min(most, capacity_ + capacity_ / 2);
  const std::int64_t capacity = std::max(particles, grown);
  Buffer next(account, GpuMemoryUse::Particles, capacity * static_cast<std::int64_t>(sizeof(Particle)));
  if (keep > 0) {
    glMemoryBarrier(GL_BUFFER_UPDATE_BARRIER_BIT);
    glCopyNamedBufferSubData(buffer_.get(), next.get(), 0, 0, keep * static_cast<std::int64_t>(sizeof(Particle)));
  }
  buffer_ = std::move(next);
  capacity_ = capacity;
  checkError("particle buffer growth");
}

void dispatchLinear(GLuint program, GLint widthLocation, std::int64_t groups) {
  if (groups <= 0) return;
  constexpr std::int64_t kMaxGroups = 65535; // GL 4.5's guaranteed minimum per axis
  const std::int64_t width = std::min(groups, kMaxGroups);
  const std::int64_t height = (groups + width - 1) / width;
  APBR_CHECK(height <= kMaxGroups, "compute grid too large");
  glProgramUniform1ui(program, widthLocation, static_cast<GLuint>(width));
  glDispatchCompute(static_cast<GLuint>(width), static_cast<GLuint>(height), 1);
}

OpbrGpuGenerator::OpbrGpuGenerator(GpuMemoryAccount& account) : account_(account) {}

void OpbrGpuGenerator::ensurePrograms() {
  if (generate_) return;
  generate_ = linkProgram(composeShader(
      {"shared.glsl", "random.glsl", "opbr_particle.glsl", "opbr_sampling.glsl", "opbr_generate.comp"}, generationDefines()));
  scan_ = linkProgram(composeShader({"opbr_scan.comp"}));
}

void OpbrGpuGenerator::releaseStaging() {
  voxels_ = Buffer();
  batch_ = Buffer();
  counts_ = Buffer();
  blockSums_ = Buffer();
  batchBricks_ = 0;
  stagedBrickSize_ = 0;
  staged_.reset();
  std::vector<float>().swap(hostVoxels_);
}

void OpbrGpuGenerator::ensureStaging(const GenerationPlan& plan) {
  std::size_t mostBricks = 0, allBricks = 0;
  for (const auto& layer : plan.layers) {
    mostBricks = std::max(mostBricks, layer.bricks.size());
    allBricks += layer.bricks.size();
  }
  if (mostBricks == 0) return;
  if (batchBricks_ > 0 && stagedBrickSize_ == plan.brickGrid.brickSize) return;
  releaseStaging();
  const std::int64_t cellsPerBrick = plan.brickGrid.brickSize * plan.brickGrid.brickSize * plan.brickGrid.brickSize;
  const auto padded = static_cast<std::int64_t>(plan.paddedVoxels());
  const std::int64_t perBrick =
      padded * 4 + cellsPerBrick * 4 + std::int64_t{sizeof(glm::ivec4)} + (cellsPerBrick / kScanBlock + 1) * 4;
  // A quarter of what the account has left: the particles need the rest.
  const std::int64_t byBudget = account_.available() / 4 / perBrick;
  const std::int64_t byCells = kMaxBatchCells / cellsPerBrick;
  // Room for every layer's bricks at once when the budget allows it (they are then staged once
  // per render); a batch's cells (one layer's bricks at a time) stay within kMaxBatchCells.
  const auto slots = std::max<std::int64_t>(
      1, std::min({static_cast<std::int64_t>(allBricks), byBudget, kMaxStagingBytes / (padded * 4)}));
  const auto bricks = std::max<std::int64_t>(1, std::min({static_cast<std::int64_t>(mostBricks), slots, byCells}));
  const std::int64_t cells = bricks * cellsPerBrick;
  const std::int64_t blocks = scanBlocks(cells);
  APBR_CHECK(blocks <= 65535, "bricks too large for one scan dispatch");
  // Locals first: if one does not fit, the others go with them.
  Buffer voxels(account_, GpuMemoryUse::Bricks, slots * padded * 4);
  Buffer batch(account_, GpuMemoryUse::Scratch,
               std::int64_t{sizeof(GenerationBatchHeader)} + slots * std::int64_t{sizeof(glm::ivec4)});
  Buffer counts(account_, GpuMemoryUse::Scratch, cells * 4);
  Buffer blockSums(account_, GpuMemoryUse::Scratch, (blocks + 1) * 4);
  voxels_ = std::move(voxels);
  batch_ = std::move(batch);
  counts_ = std::move(counts);
  blockSums_ = std::move(blockSums);
  batchBricks_ = static_cast<int>(bricks);
  slots_ = static_cast<std::size_t>(slots);
  stagedBrickSize_ = plan.brickGrid.brickSize;
  hostVoxels_.resize(static_cast<std::size_t>(bricks * padded));
}

void OpbrGpuGenerator::stage(BrickCache& bricks, std::int64_t step, const GenerationPlan& plan,
                             const particles::LayerPlan& layer, std::size_t firstBrick, std::size_t count,
                             std::size_t firstSlot) {
  const std::size_t padded = plan.paddedVoxels();
  for (std::size_t done = 0; done < count;) {
    // The host buffer holds one batch; a whole plan is staged batch by batch.
    const std::size_t n = std::min(count - done, static_cast<std::size_t>(batchBricks_));
    // The CPU converts bricks to padded floats (the same function the CPU generator samples),
    // several threads at once: it is the part of GPU generation that runs here.
    std::atomic<std::size_t> next{0};
    runWorkers(workerCount(0, static_cast<long long>(n)), [&](int, const std::atomic<bool>& failed) {
      for (std::size_t i = next++; i < n && !failed; i = next++)
        particles::loadPaddedBrick(bricks, step, plan, layer, layer.bricks[firstBrick + done + i],
                                   hostVoxels_.data() + i * padded);
    });
    const std::size_t slot = firstSlot + done;
    glNamedBufferSubData(voxels_.get(), static_cast<GLintptr>(slot * padded * sizeof(float)),
                         static_cast<GLsizeiptr>(n * padded * sizeof(float)), hostVoxels_.data());
    std::vector<glm::ivec4> origins(n);
    for (std::size_t i = 0; i < n; ++i) {
      const Index3 b = plan.brickGrid.voxelBegin(layer.bricks[firstBrick + done + i]);
      origins[i] = glm::ivec4(static_cast<int>(b[0]), static_cast<int>(b[1]), static_cast<int>(b[2]), 0);
    }
    glNamedBufferSubData(batch_.get(), static_cast<GLintptr>(sizeof(GenerationBatchHeader) + slot * sizeof(glm::ivec4)),
                         static_cast<GLsizeiptr>(n * sizeof(glm::ivec4)), origins.data());
    done += n;
  }
}

SetLayout OpbrGpuGenerator::generate(BrickCache& bricks, std::int64_t step, const GenerationPlan& plan, int ensemble,
                                     std::uint32_t seed, ParticleBuffer& target) {
  ensurePrograms();
  ensureStaging(plan);
  SetLayout layout;
  layout.layerBegin.assign(plan.layers.size() + 1, 0);
  for (const auto& layer : plan.layers) layout.quantisation.push_back(layer.quantisation);
  if (batchBricks_ == 0) return layout; // nothing occupied

  const GLuint gp = generate_.get();
  setPlanUniforms(plan, ensemble, seed);
  const GenerationBatchHeader zero{};
  glNamedBufferSubData(batch_.get(), 0, sizeof(zero), &zero);
  const std::optional<std::vector<std::size_t>> layerSlot = stageWhole(bricks, step, plan);
  const bool whole = layerSlot.has_value();
  const std::int64_t cellsPerBrick = plan.brickGrid.brickSize * plan.brickGrid.brickSize * plan.brickGrid.brickSize;
  std::int64_t total = 0;
  for (std::size_t l = 0; l < plan.layers.size(); ++l) {
    layout.layerBegin[l] = total;
    if (layout.capReached) continue;
    const particles::LayerPlan& layer = plan.layers[l];
    glProgramUniform1ui(gp, location(gp, "layerIndex"), static_cast<GLuint>(l));
    glProgramUniform2f(gp, location(gp, "quantisation"), layer.quantisation.low, layer.quantisation.scale);
    const auto batch = static_cast<std::size_t>(batchBricks_);
    for (std::size_t start = 0; start < layer.bricks.size() && !layout.capReached; start += batch) {
      const std::size_t n = std::min(layer.bricks.size() - start, batch);
      if (!whole) stage(bricks, step, plan, layer, start, n, 0);
      glProgramUniform1ui(gp, location(gp, "slotBase"), static_cast<GLuint>(whole ? (*layerSlot)[l] + start : 0));
      const std::int64_t cells = static_cast<std::int64_t>(n) * cellsPerBrick;
      const std::int64_t batchTotal = countBatch(cells);
      const std::int64_t wanted = total + batchTotal;
      const std::int64_t kept = std::min(wanted, plan.maxParticles);
      layout.capReached = wanted > plan.maxParticles;
      if (kept > total) writeBatch(cells, total, kept, batchTotal, plan, target);
      total = kept;
    }
  }
  layout.layerBegin.back() = total;
  layout.count = total;
  GenerationBatchHeader header{};
  glMemoryBarrier(GL_BUFFER_UPDATE_BARRIER_BIT);
  glGetNamedBufferSubData(batch_.get(), 0, sizeof(header), &header);
  layout.cappedCells = header.cappedCells;
  layout.candidates = static_cast<std::int64_t>((std::uint64_t{header.candidatesHigh} << 32) | header.candidatesLow);
  glUseProgram(0);
  checkError("O-PBR particle generation");
  return layout;
}

void OpbrGpuGenerator::setPlanUniforms(const GenerationPlan& plan, int ensemble, std::uint32_t seed) {
  const GLuint gp = generate_.get();
  glProgramUniform3i(gp, location(gp, "gridDims"), static_cast<GLint>(plan.dims[0]), static_cast<GLint>(plan.dims[1]),
                     static_cast<GLint>(plan.dims[2]));
  glProgramUniform3fv(gp, location(gp, "boxHigh"), 1, glm::value_ptr(plan.boxHigh));
  glProgramUniform1i(gp, location(gp, "brickSize"), static_cast<GLint>(plan.brickGrid.brickSize));
  glProgramUniform1i(gp, location(gp, "paddedEdge"), plan.paddedEdge());
  glProgramUniform1ui(gp, location(gp, "ensemble"), static_cast<GLuint>(ensemble));
  glProgramUniform1ui(gp, location(gp, "seed"), seed);
  glProgramUniform1f(gp, location(gp, "meanScale"), plan.meanScale);
  glProgramUniform1ui(gp, location(gp, "maxPerCell"), plan.maxPerCell);
  glProgramUniform1ui(gp, location(gp, "maxCandidates"), plan.maxCandidates);
  glProgramUniformMatrix4fv(gp, location(gp, "worldFromIndex"), 1, GL_FALSE, glm::value_ptr(plan.worldFromIndex));
  glProgramUniformMatrix3fv(gp, location(gp, "gradientToWorld"), 1, GL_FALSE, glm::value_ptr(plan.gradientToWorld));
}

std::optional<std::vector<std::size_t>> OpbrGpuGenerator::stageWhole(BrickCache& bricks, std::int64_t step,
                                                                     const GenerationPlan& plan) {
  std::vector<std::size_t> layerSlot;
  std::size_t allBricks = 0;
  StagedBricks identity{&bricks, step, {}};
  for (const auto& layer : plan.layers) {
    layerSlot.push_back(allBricks);
    allBricks += layer.bricks.size();
    identity.layers.emplace_back(layer.field, layer.infLow, layer.infHigh, layer.missingValue, layer.bricks);
  }
  if (allBricks > slots_) {
    staged_.reset();
    return std::nullopt;
  }
  if (staged_ != identity) {
    staged_.reset();
    for (std::size_t l = 0; l < plan.layers.size(); ++l)
      stage(bricks, step, plan, plan.layers[l], 0, plan.layers[l].bricks.size(), layerSlot[l]);
    staged_ = std::move(identity);
  }
  return layerSlot;
}

void OpbrGpuGenerator::bindBatch() const {
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, kPaddedVoxels, voxels_.get());
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, kGenerationBatch, batch_.get());
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, kCellCounts, counts_.get());
}

std::int64_t OpbrGpuGenerator::countBatch(std::int64_t cells) {
  const GLuint gp = generate_.get();
  const GLuint sp = scan_.get();
  const std::int64_t blocks = scanBlocks(cells);
  // 1. Count the kept particles per cell.
  bindBatch();
  glUseProgram(gp);
  glProgramUniform1ui(gp, location(gp, "cellCount"), static_cast<GLuint>(cells));
  glProgramUniform1ui(gp, location(gp, "countMode"), 1u);
  dispatchLinear(gp, location(gp, "dispatchWidth"), generateGroups(cells));
  glMemoryBarrier(GL_SHADER_STORAGE_BARRIER_BIT);
  // 2. Counts to offsets, and the batch's total.
  glUseProgram(sp);
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, kScanBlockSums, blockSums_.get());
  glProgramUniform1ui(sp, location(sp, "count"), static_cast<GLuint>(cells));
  glProgramUniform1ui(sp, location(sp, "blockCount"), static_cast<GLuint>(blocks));
  for (GLuint mode : {0u, 1u, 2u}) {
    glProgramUniform1ui(sp, location(sp, "mode"), mode);
    glDispatchCompute(mode == 1u ? 1u : static_cast<GLuint>(blocks), 1, 1);
    glMemoryBarrier(GL_SHADER_STORAGE_BARRIER_BIT);
  }
  glMemoryBarrier(GL_BUFFER_UPDATE_BARRIER_BIT);
  std::uint32_t batchTotal = 0;
  glGetNamedBufferSubData(blockSums_.get(), static_cast<GLintptr>(blocks * 4), 4, &batchTotal);
  return batchTotal;
}

void OpbrGpuGenerator::writeBatch(std::int64_t cells, std::int64_t total, std::int64_t kept, std::int64_t batchTotal,
                                  const GenerationPlan& plan, ParticleBuffer& target) {
  // 3. Write the particles at their offsets.
  const GLuint gp = generate_.get();
  target.reserve(account_, kept, total, plan.maxParticles);
  bindBatch();
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, kParticles, target.get());
  glUseProgram(gp);
  glProgramUniform1ui(gp, location(gp, "countMode"), 0u);
  glProgramUniform1ui(gp, location(gp, "outputBase"), static_cast<GLuint>(total));
  glProgramUniform1ui(gp, location(gp, "outputLimit"), static_cast<GLuint>(kept));
  glProgramUniform1ui(gp, location(gp, "batchTotal"), static_cast<GLuint>(batchTotal));
  dispatchLinear(gp, location(gp, "dispatchWidth"), generateGroups(cells));
  glMemoryBarrier(GL_SHADER_STORAGE_BARRIER_BIT | GL_BUFFER_UPDATE_BARRIER_BIT);
}

} // namespace apbr::renderer::gl
