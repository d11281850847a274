#include "render_worker.hpp"

#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/gpu_context.hpp"

#include <spdlog/spdlog.h>
#include <turbojpeg.h>

#include <algorithm>
#include <chrono>
#include <cmath>

namespace apbr::server {

namespace {

double millisecondsSince(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
}

std::int64_t occupiedBytes(const RenderJob& job) {
  // TODO(issue 4): the adaptive controller's S_D (frustum-culled, per layer) replaces this
  // whole-volume estimate of the occupied bricks.
  const auto& info = job.dataset->store.info();
  const renderer::BrickOccupancy occupancy(job.dataset->store, job.step, job.layers);
  std::int64_t voxelBytes = 0;
  for (const auto& layer : job.layers)
    voxelBytes = std::max<std::int64_t>(voxelBytes, static_cast<std::int64_t>(renderer::bytesPerVoxel(info.fields[layer.field].type)));
  const std::int64_t brickVoxels = info.brickSize * info.brickSize * info.brickSize;
  return occupancy.occupiedCount() * brickVoxels * voxelBytes * static_cast<std::int64_t>(job.layers.size());
}

} // namespace

OpenDataset::OpenDataset(const std::filesystem::path& path, std::int64_t cacheBytes)
    : store(path), cache(store, cacheBytes) {
  for (std::size_t m = 0; m < store.info().meshes.size(); ++m) meshes.push_back(store.readMesh(m));
}

std::vector<unsigned char> encodeJpeg(const renderer::Image& image, const glm::dvec3& background, int quality) {
  std::vector<unsigned char> rgb(image.pixelCount() * 3);
  for (std::size_t i = 0; i < image.pixelCount(); ++i) {
    const float alpha = std::clamp(image.rgba[4 * i + 3], 0.0f, 1.0f);
    for (int c = 0; c < 3; ++c) {
      // Premultiplied colour over the background: c + (1 - a) * bg.
      const double v = double(image.rgba[4 * i + c]) + (1.0 - alpha) * background[c];
      rgb[3 * i + c] = static_cast<unsigned char>(std::lround(std::clamp(v, 0.0, 1.0) * 255.0));
    }
  }
  tjhandle handle = tjInitCompress();
  if (!handle) throw std::runtime_error(std::string("turbojpeg: ") + tjGetErrorStr());
  unsigned char* out = nullptr;
  unsigned long size = 0;
  const int rc = tjCompress2(handle, rgb.data(), image.width, 0, image.height, TJPF_RGB, &out, &size, TJSAMP_420,
                             quality, TJFLAG_FASTDCT);
  std::string error = rc != 0 ? tjGetErrorStr2(handle) : "";
  std::vector<unsigned char> jpeg;
  if (rc == 0) jpeg.assign(out, out + size);
  tjFree(out);
  tjDestroy(handle);
  if (rc != 0) throw std::runtime_error("turbojpeg: " + error);
  return jpeg;
}

RenderWorker::RenderWorker(std::int64_t totalBudgetBytes, int maxSessions)
    : account_("server", totalBudgetBytes), maxSlots_(static_cast<std::size_t>(maxSessions)),
      thread_([this] { run(); }) {}

RenderWorker::~RenderWorker() { stop(); }

void RenderWorker::stop() {
  {
    std::lock_guard lock(mutex_);
    stopping_ = true;
  }
  wake_.notify_all();
  if (thread_.joinable()) thread_.join();
}

bool RenderWorker::addSession(std::uint64_t session, std::int64_t budgetBytes) {
  std::lock_guard lock(mutex_);
  std::size_t live = 0;
  for (const auto& [id, slot] : slots_) live += slot.removed ? 0 : 1;
  if (stopping_ || live >= maxSlots_ || slots_.count(session)) return false;
  slots_[session].budgetBytes = budgetBytes;
  return true;
}

void RenderWorker::removeSession(std::uint64_t session) {
  {
    std::lock_guard lock(mutex_);
    auto it = slots_.find(session);
    if (it == slots_.end()) return;
    it->second.removed = true;
    it->second.job.reset();
    it->second.done = nullptr;
  }
  wake_.notify_all();
}

void RenderWorker::submit(std::uint64_t session, RenderJob job, RenderCallback done) {
  {
    std::lock_guard lock(mutex_);
    auto it = slots_.find(session);
    if (stopping_ || it == slots_.end() || it->second.removed) return;
    it->second.job = std::move(job); // replaces a job not started yet: the newest request wins
    it->second.done = std::move(done);
  }
  wake_.notify_all();
}

void RenderWorker::run() {
  std::unique_ptr<renderer::GpuContext> context;
  std::string contextError;
  std::map<std::uint64_t, SessionGpu> sessions; // touched on this thread only
  for (;;) {
    std::uint64_t session = 0;
    std::optional<RenderJob> job;
    RenderCallback done;
    std::int64_t budget = 0;
    std::vector<std::uint64_t> removed;
    {
      std::unique_lock lock(mutex_);
      // No timeout: every state change (job, removal, stop) notifies.
      wake_.wait(lock, [&] {
        if (stopping_) return true;
        for (const auto& [id, slot] : slots_)
          if (slot.removed || slot.job) return true;
        return false;
      });
      for (auto it = slots_.begin(); it != slots_.end();) {
        if (it->second.removed) {
          removed.push_back(it->first);
          it = slots_.erase(it);
        } else {
          ++it;
        }
      }
      if (stopping_) break;
      // Round-robin: the first session after the last one served that has a job, wrapping.
      auto pick = slots_.upper_bound(lastServed_);
      for (std::size_t n = 0; n < slots_.size() && !job; ++n, ++pick) {
        if (pick == slots_.end()) pick = slots_.begin();
        if (pick->second.job) {
          session = pick->first;
          job = std::move(pick->second.job);
          pick->second.job.reset();
          done = std::move(pick->second.done);
          budget = pick->second.budgetBytes;
          lastServed_ = session;
        }
      }
    }
    for (auto id : removed) sessions.erase(id); // frees the session's GPU memory, then its account
    if (!job) continue;

    RenderResult result;
    try {
      if (!context && contextError.empty()) {
        try {
          context = std::make_unique<renderer::GpuContext>();
          spdlog::info("render worker: GL renderer {}", context->info().renderer);
        } catch (const std::exception& e) {
          contextError = e.what();
          spdlog::error("render worker: no GPU context: {}", contextError);
        }
      }
      if (!context) throw std::runtime_error("no GPU context: " + contextError);
      auto& gpu = sessions[session];
      if (!gpu.renderer) {
        gpu.account = std::make_unique<renderer::GpuMemoryAccount>("session " + std::to_string(session), budget, &account_);
        gpu.renderer = std::make_unique<renderer::GpuRenderer>(*context, *gpu.account);
      }
      result = render(session, gpu, *job);
    } catch (const renderer::GpuBudgetExceeded& e) {
      result.errorCode = protocol::ErrorCode::BudgetExceeded;
      result.errorMessage = e.what();
    } catch (const renderer::RequestError& e) {
      result.errorCode = protocol::ErrorCode::BadValue;
      result.errorMessage = e.what();
    } catch (const renderer::DataError& e) {
      result.errorCode = protocol::ErrorCode::DataError;
      result.errorMessage = e.what();
    } catch (const std::exception& e) {
      result.errorCode = protocol::ErrorCode::Internal;
      result.errorMessage = e.what();
    }
    {
      // A session removed while its job ran gets no result; its GPU memory goes next round.
      std::lock_guard lock(mutex_);
      auto it = slots_.find(session);
      if (it == slots_.end() || it->second.removed) continue;
    }
    try {
      done(std::move(result));
    } catch (const std::exception& e) {
      spdlog::error("render worker: session {}: result callback failed: {}", session, e.what());
    }
  }
  sessions.clear(); // GPU objects go while the context still exists
}

RenderResult RenderWorker::render(std::uint64_t /*session*/, SessionGpu& gpu, const RenderJob& job) {
  RenderResult result;
  auto settings = job.settings;
  if (job.mode == protocol::RenderMode::Auto) {
    // TODO(issue 4): replace with the adaptive controller (frustum S_D against S_GPU, switch
    // events, streaming bricks while O-PBR keeps drawing).
    result.frustumDataBytes = occupiedBytes(job);
    settings.method = result.frustumDataBytes < gpu.account->available() ? renderer::GpuMethod::Ipbr
                                                                         : renderer::GpuMethod::Opbr;
  } else {
    settings.method = job.mode == protocol::RenderMode::Ipbr ? renderer::GpuMethod::Ipbr : renderer::GpuMethod::Opbr;
  }
  settings.ensembles = settings.method == renderer::GpuMethod::Ipbr ? job.ensembles : job.lr;
  renderer::GpuRenderStats stats;
  const auto renderStart = std::chrono::steady_clock::now();
  const auto image = gpu.renderer->render(job.dataset->cache, job.step, job.layers, job.dataset->meshes, job.camera,
                                          settings, &stats);
  result.renderMs = millisecondsSince(renderStart);
  const auto encodeStart = std::chrono::steady_clock::now();
  result.jpeg = encodeJpeg(image, job.background, job.jpegQuality);
  result.encodeMs = millisecondsSince(encodeStart);
  result.ok = true;
  result.width = image.width;
  result.height = image.height;
  result.method = stats.method == renderer::GpuMethod::Ipbr ? protocol::RenderMethod::Ipbr : protocol::RenderMethod::Opbr;
  result.ensembles = stats.ensembles;
  result.sessionUsedBytes = gpu.account->used();
  result.particleBytes = stats.particleBytes;
  result.brickBytes = stats.brickBytes;
  return result;
}

} // namespace apbr::server
