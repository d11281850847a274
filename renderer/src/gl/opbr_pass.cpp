// O-PBR: the Lr particle sets (generated on the GPU or the CPU, kept resident when they fit the
// account, else generated per ensemble into one reused buffer) and their projection by depth
// atomics in compute shaders (DESIGN.md 6).
#include "gl/opbr_pass.hpp"

#include "apbr/renderer/particles.hpp"
#include "gl/opbr_generator.hpp"
#include "gl/scene_buffers.hpp"
#include "gl/shader_shared.hpp"
#include "gl/shader_sources.hpp"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <optional>
#include <string>
#include <utility>

namespace apbr::renderer::gl {

namespace {

/// Largest reach of a particle's footprint in pixels (see opbr_splat.comp): 32 px keeps one
/// invocation under about 4400 pixel visits (its bounding box); only particles within 1/64 of
/// the default view distance of the eye (a camera inside the volume) reach it.
constexpr float kMaxFootprintPixels = 32.0f;

/// What a prepared set of particles depends on. The TF's colour is not part of it: particles
/// store their scalar and the colour is looked up at projection, so a colour edit reuses them.
struct LayerKey {
  std::size_t field = 0;
  std::vector<std::pair<double, double>> opacity;
  double dtRef = 0.0;
  ScalarQuantisation quantisation;
  bool operator==(const LayerKey&) const = default;
};

struct PreparedKey {
  const BrickSource* source = nullptr; // a source's steps are immutable (as for BrickCache)
  std::int64_t step = 0;
  std::vector<LayerKey> layers;
  double radius = 0.0;
  int repetitions = 0;
  std::uint32_t seed = 0;
  std::int64_t maxPerCell = 0;
  std::int64_t maxParticles = 0;
  bool gpuGeneration = false;
  bool operator==(const PreparedKey&) const = default;
};

struct ResidentSet {
  Buffer buffer;
  SetLayout layout;
};

PreparedKey preparedKey(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                        const ParticleSettings& particles, double radius, int repetitions, std::uint32_t seed) {
  PreparedKey key;
  key.source = &bricks.source();
  key.step = step;
  for (const FieldLayer& layer : layers) {
    LayerKey lk;
    lk.field = layer.field;
    for (const OpacityPoint& p : layer.tf.opacityPoints()) lk.opacity.emplace_back(p.value, p.alpha);
    lk.dtRef = layer.tf.dtRef();
    lk.quantisation = particleScalarQuantisation(bricks.source(), step, layer);
    key.layers.push_back(std::move(lk));
  }
  key.radius = radius;
  key.repetitions = repetitions;
  key.seed = seed;
  key.maxPerCell = particles.maxPerCell;
  key.maxParticles = particles.maxParticles;
  key.gpuGeneration = (particles.generator == ParticleGenerator::Gpu);
  return key;
}

GLint location(GLuint program, const char* name) { return glGetUniformLocation(program, name); }

double mebibytes(double bytes) { return bytes / double(1 << 20); }

/// Adds one set's counts to a render's statistics.
void addSetStats(GpuRenderStats& stats, const SetLayout& layout) {
  stats.particles += layout.count;
  stats.cappedCells += layout.cappedCells;
  stats.particleCapReached = stats.particleCapReached || layout.capReached;
}

} // namespace

struct OpbrPass::Impl {
  explicit Impl(GpuMemoryAccount& a) : account(a), generator(a) {}

  GpuMemoryAccount& account;
  OpbrGpuGenerator generator;
  Program clear, splat, resolve;

  std::optional<PreparedKey> key;
  std::vector<ResidentSet> sets; // resident mode: one per ensemble
  bool perEnsemble = false;      // the sets did not fit: set e is generated when ensemble e is drawn

  // What generation needs after prepare (per-ensemble mode): valid during one render only.
  std::vector<FieldLayer> layers;
  std::optional<particles::GenerationPlan> plan;
  BrickCache* bricks = nullptr;
  std::int64_t step = 0;
  std::uint32_t seed = 0;
  bool gpuGeneration = true;
  double radius = 1.0;

  ParticleBuffer scratch;  // GPU generation's target; the per-ensemble mode's one buffer
  ParticleSet hostSet;     // the CPU generator's latest set
  int hostSetIndex = -1;
  SetLayout scratchLayout;
  int scratchSet = -1;     // which set the scratch buffer holds, -1: none (or a partial one)

  Texture depthKeys, winners;
  int width = 0, height = 0;

  GpuRenderStats* stats = nullptr; // the current render's, for the per-ensemble mode
  bool warned = false;
  OpbrPass::SetProvider provider;  // CPU sets from here when set (OpbrPass::setProvider)

  void releaseSets() {
    sets.clear();
    releaseGenerationBuffers();
    key.reset();
    plan.reset();
    layers.clear();
    perEnsemble = false;
  }

  /// Generates set e: into `scratch` (GPU) or `hostSet` (CPU).
  SetLayout makeSet(int e) {
    scratchSet = -1;
    hostSetIndex = -1;
    if (gpuGeneration) {
      SetLayout layout = generator.generate(*bricks, step, *plan, e, seed, scratch);
      scratchSet = e;
      return layout;
    }
    hostSet = provider ? provider(*plan, step, e, seed) : particles::generateSet(*bricks, step, *plan, e, seed, 0);
    hostSetIndex = e;
    return SetLayout::of(hostSet);
  }

  /// An exactly sized resident copy of the set makeSet just made.
  Buffer residentCopy(const SetLayout& layout) {
    const std::int64_t bytes = layout.count * static_cast<std::int64_t>(sizeof(Particle));
    if (!gpuGeneration) return Buffer(account, GpuMemoryUse::Particles, bytes, hostSet.particles.data(), 0);
    Buffer buffer(account, GpuMemoryUse::Particles, bytes, nullptr, 0);
    if (bytes > 0) {
      glMemoryBarrier(GL_BUFFER_UPDATE_BARRIER_BIT);
      glCopyNamedBufferSubData(scratch.get(), buffer.get(), 0, 0, bytes);
    }
    return buffer;
  }

  /// The generation's scratch, host set and staging, between sets of the resident mode.
  void releaseGenerationBuffers() {
    scratch.reset();
    scratchSet = -1;
    hostSet = ParticleSet{};
    hostSetIndex = -1;
    generator.releaseStaging();
  }

  /// Resident mode: makes the sets up to `ensemble` that are not made yet. Returns false when one
  /// does not fit the account; the pass is then in per-ensemble mode (the sets made so far freed).
  bool makeResidentUpTo(int ensemble) {
    while (static_cast<int>(sets.size()) <= ensemble) {
      const auto start = std::chrono::steady_clock::now();
      try {
        const SetLayout layout = makeSet(static_cast<int>(sets.size()));
        sets.push_back({residentCopy(layout), layout});
        releaseGenerationBuffers();
        if (stats) {
          stats->generationSeconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
          addSetStats(*stats, layout);
          stats->particleBytes = account.used(GpuMemoryUse::Particles);
        }
        warnOfCaps(layout.cappedCells, layout.capReached);
      } catch (const GpuBudgetExceeded&) {
        sets.clear();
        releaseGenerationBuffers();
        perEnsemble = true;
        spdlog::info("O-PBR: particle set {} does not fit the account '{}' ({:.1f} MiB left); generating each set "
                     "when its ensemble is drawn, into one reused buffer",
                     ensemble, account.name(), mebibytes(double(account.available())));
        return false;
      }
    }
    return true;
  }

  /// Makes the scratch buffer hold set e (per-ensemble mode), generating it unless it is there
  /// (GPU) or was the CPU generator's latest (the set made in prepare).
  void loadScratch(int e) {
    if (scratchSet == e) return;
    if (gpuGeneration) {
      scratchLayout = makeSet(e);
      return;
    }
    if (hostSetIndex != e) makeSet(e);
    scratchLayout = SetLayout::of(hostSet);
    const std::int64_t count = std::max<std::int64_t>(scratchLayout.count, 1);
    scratch.reserve(account, count, 0, count);
    if (scratchLayout.count > 0)
      glNamedBufferSubData(scratch.get(), 0, scratchLayout.count * static_cast<std::int64_t>(sizeof(Particle)),
                           hostSet.particles.data());
    hostSet = ParticleSet{};
    hostSetIndex = -1;
    scratchSet = e;
  }

  /// The statistics of the resident sets made so far.
  void reportResidentSets(GpuRenderStats& out) {
    out.particles = 0;
    out.cappedCells = 0;
    out.particleCapReached = false;
    for (const ResidentSet& s : sets) addSetStats(out, s.layout);
    out.particleBytes = account.used(GpuMemoryUse::Particles);
    warnOfCaps(out.cappedCells, out.particleCapReached);
  }

  void warnOfCaps(std::int64_t cappedCells, bool capReached) {
    if (warned || (cappedCells == 0 && !capReached)) return;
    warned = true;
    spdlog::warn("O-PBR: particle caps bit ({} cells clipped at {} particles{}): where alpha is near 1 the "
                 "image is more transparent than the volume; a larger radius or higher caps fix it",
                 cappedCells, plan ? plan->maxPerCell : 0,
                 capReached ? ", and a set clipped at maxParticles" : "");
  }

  void ensurePrograms() {
    if (clear) return;
    const std::string defines = "#define OPBR_MAX_FOOTPRINT " + std::to_string(kMaxFootprintPixels) + "\n";
    clear = linkProgram(composeShader({"shared.glsl", "opbr_clear.comp"}));
    splat = linkProgram(composeShader({"shared.glsl", "random.glsl", "opbr_particle.glsl", "opbr_splat.comp"}, defines));
    resolve = linkProgram(composeShader({"shared.glsl", "shading.glsl", "opbr_particle.glsl", "opbr_resolve.comp"}));
  }

  void ensureTargets(int w, int h) {
    if (w == width && h == height && depthKeys) return;
    depthKeys = Texture();
    winners = Texture();
    depthKeys = Texture::create2D(account, GpuMemoryUse::RenderTargets, GL_R32UI, w, h);
    winners = Texture::create2D(account, GpuMemoryUse::RenderTargets, GL_R32UI, w, h);
    width = w;
    height = h;
  }

  void project(EnsembleAccumulator& acc, const MeshPass& meshes, const SetLayout& layout, GLuint buffer) {
    const GLuint groupsX = pixelGroups(acc.width()), groupsY = pixelGroups(acc.height());
    bindFusionImages(acc, meshes);
    glBindImageTexture(kDepthKeysImage, depthKeys.get(), 0, GL_FALSE, 0, GL_READ_WRITE, GL_R32UI);
    glBindImageTexture(kWinnersImage, winners.get(), 0, GL_FALSE, 0, GL_READ_WRITE, GL_R32UI);
    glBindBufferBase(GL_SHADER_STORAGE_BUFFER, kParticles, buffer);
    glMemoryBarrier(GL_SHADER_IMAGE_ACCESS_BARRIER_BIT | GL_TEXTURE_FETCH_BARRIER_BIT | GL_SHADER_STORAGE_BARRIER_BIT);

    glUseProgram(clear.get());
    glDispatchCompute(groupsX, groupsY, 1);
    glMemoryBarrier(GL_SHADER_IMAGE_ACCESS_BARRIER_BIT);

    if (layout.count > 0) {
      const GLuint sp = splat.get();
      glUseProgram(sp);
      glProgramUniform1ui(sp, location(sp, "particleCount"), static_cast<GLuint>(layout.count));
      glProgramUniform1f(sp, location(sp, "radius"), static_cast<float>(radius));
      const GLint widthLocation = location(sp, "dispatchWidth");
      const std::int64_t groups = (layout.count + kSplatGroupSize - 1) / kSplatGroupSize;
      for (GLuint pass : {0u, 1u}) { // nearest depth per pixel, then the lowest index at it
        glProgramUniform1ui(sp, location(sp, "winnerPass"), pass);
        dispatchLinear(sp, widthLocation, groups);
        glMemoryBarrier(GL_SHADER_IMAGE_ACCESS_BARRIER_BIT);
      }
    }

    const GLuint rp = resolve.get();
    glUseProgram(rp);
    const std::size_t layerCount = layout.layerBegin.empty() ? 0 : layout.layerBegin.size() - 1;
    std::vector<GLuint> begins(kMaxLayers + 1, static_cast<GLuint>(layout.count));
    std::vector<GLfloat> quantisation(2 * kMaxLayers, 0.0f);
    for (std::size_t l = 0; l < layerCount; ++l) {
      begins[l] = static_cast<GLuint>(layout.layerBegin[l]);
      quantisation[2 * l] = layout.quantisation[l].low;
      quantisation[2 * l + 1] = layout.quantisation[l].scale;
    }
    glProgramUniform1uiv(rp, location(rp, "layerBegin"), kMaxLayers + 1, begins.data());
    glProgramUniform2fv(rp, location(rp, "quantisation"), kMaxLayers, quantisation.data());
    glProgramUniform1ui(rp, location(rp, "layerCount"), static_cast<GLuint>(layerCount));
    glDispatchCompute(groupsX, groupsY, 1);
    // The next ensemble's mesh pass draws into textures this pass read, and read-back follows.
    glMemoryBarrier(GL_SHADER_IMAGE_ACCESS_BARRIER_BIT | GL_TEXTURE_FETCH_BARRIER_BIT | GL_FRAMEBUFFER_BARRIER_BIT |
                    GL_TEXTURE_UPDATE_BARRIER_BIT);
    glUseProgram(0);
    checkError("O-PBR projection");
  }
};

OpbrPass::OpbrPass(GpuMemoryAccount& account) : impl_(std::make_unique<Impl>(account)) {}

OpbrPass::~OpbrPass() = default;

void OpbrPass::prepare(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                       const BrickOccupancy& occupancy, const ParticleSettings& particles, double radius, int repetitions,
                       std::uint32_t seed, GpuRenderStats& stats) {
  Impl& d = *impl_;
  APBR_CHECK(repetitions >= 1, "O-PBR needs at least one particle set");
  d.stats = &stats;
  d.warned = false;

  PreparedKey key = preparedKey(bricks, step, layers, particles, radius, repetitions, seed);
  if (d.key && *d.key == key && !d.perEnsemble && !d.sets.empty()) {
    d.layers = layers; // the colour TF may have changed; the sets have not
    d.reportResidentSets(stats);
    return;
  }

  d.releaseSets();
  try {
    d.layers = layers;
    d.plan = particles::makeGenerationPlan(bricks.source(), step, d.layers, occupancy, radius, particles.maxPerCell,
                                           particles.maxParticles);
    // A set is one SSBO: the driver's largest block bounds it as the set cap does (and is
    // reported the same way, as particleCapReached).
    GLint64 largestBlock = 0;
    glGetInteger64v(GL_MAX_SHADER_STORAGE_BLOCK_SIZE, &largestBlock);
    if (largestBlock > 0)
      d.plan->maxParticles = std::min<std::int64_t>(d.plan->maxParticles, largestBlock / std::int64_t(sizeof(Particle)));
    d.bricks = &bricks;
    d.step = step;
    d.seed = seed;
    d.gpuGeneration = (particles.generator == ParticleGenerator::Gpu);
    d.radius = radius;
    // GPU generation reads the opacity TFs; the renderer binds its own copy only after prepare.
    std::optional<TransferFunctionBuffers> tfBuffers;
    if (d.gpuGeneration) {
      tfBuffers.emplace(d.account, d.layers);
      tfBuffers->bind();
    }
    SetLayout layout = d.makeSet(0);
    // Resident needs Lr exact copies next to the generation buffers held now. The Lr sets hold
    // about Poisson(Lr n) particles together (n: this set's count), so 5 standard deviations
    // cover them; a set that still does not fit falls back below.
    const double setBytes = static_cast<double>(layout.count) * sizeof(Particle);
    const double all = static_cast<double>(repetitions) * static_cast<double>(layout.count);
    const double needed = (all + 5.0 * std::sqrt(all) + 64.0) * sizeof(Particle);
    bool resident = static_cast<double>(d.account.available()) >= needed;
    // Only set 0 is made now; set e is made when ensemble e is first drawn (renderEnsemble), so
    // the first image waits for one set, not Lr, and a refinement that stops early never makes
    // the rest.
    if (resident) {
      try {
        d.sets.push_back({d.residentCopy(layout), layout});
      } catch (const GpuBudgetExceeded&) {
        d.sets.clear();
        resident = false;
      }
    }
    if (resident) {
      d.releaseGenerationBuffers();
    } else {
      d.perEnsemble = true;
      spdlog::info("O-PBR: {} particle sets of about {:.1f} MiB each do not fit the account '{}' ({:.1f} MiB left); "
                   "generating each set when its ensemble is drawn, into one reused buffer",
                   repetitions, mebibytes(setBytes), d.account.name(), mebibytes(double(d.account.available())));
      // The set made last (if it was made whole) is drawn without being made again; loading
      // it now also shows here, not mid-render, when not even one set fits.
      const int last = d.gpuGeneration ? d.scratchSet : d.hostSetIndex;
      if (last >= 0) {
        if (d.gpuGeneration) d.scratchLayout = layout;
        d.loadScratch(last);
      }
    }
    if (d.gpuGeneration) glFinish(); // generation time is measured to the GPU's end
    d.key = std::move(key);
    d.reportResidentSets(stats);
  } catch (...) {
    d.releaseSets();
    throw;
  }
}

void OpbrPass::renderEnsemble(EnsembleAccumulator& accumulator, const MeshPass& meshes, int ensemble) {
  Impl& d = *impl_;
  try {
    d.ensurePrograms();
    d.ensureTargets(accumulator.width(), accumulator.height());
    if (!d.perEnsemble) {
      APBR_CHECK(ensemble >= 0 && d.key && ensemble < d.key->repetitions, "O-PBR: no particle set for this ensemble");
      d.makeResidentUpTo(ensemble);
    }
    if (d.perEnsemble) {
      APBR_CHECK(d.plan.has_value(), "O-PBR: renderEnsemble without prepare");
      const auto start = std::chrono::steady_clock::now();
      const bool generated = d.scratchSet != ensemble;
      d.loadScratch(ensemble);
      if (d.stats) {
        if (generated)
          d.stats->generationSeconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
        addSetStats(*d.stats, d.scratchLayout);
        d.stats->particleBytes = d.account.used(GpuMemoryUse::Particles);
      }
      d.warnOfCaps(d.scratchLayout.cappedCells, d.scratchLayout.capReached);
      d.project(accumulator, meshes, d.scratchLayout, d.scratch.get());
      return;
    }
    APBR_CHECK(ensemble >= 0 && static_cast<std::size_t>(ensemble) < d.sets.size(), "O-PBR: no particle set for this ensemble");
    const ResidentSet& set = d.sets[static_cast<std::size_t>(ensemble)];
    d.project(accumulator, meshes, set.layout, set.buffer.get());
  } catch (const GpuBudgetExceeded&) {
    release();
    throw;
  }
}

void OpbrPass::setProvider(SetProvider provider) { impl_->provider = std::move(provider); }

void OpbrPass::release() {
  impl_->releaseSets();
  impl_->depthKeys = Texture();
  impl_->winners = Texture();
  impl_->width = impl_->height = 0;
}

} // namespace apbr::renderer::gl
