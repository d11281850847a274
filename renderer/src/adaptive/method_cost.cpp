#include "apbr/renderer/method_cost.hpp"

#include "apbr/renderer/errors.hpp"

#include <algorithm>
#include <cmath>
#include <string>

namespace apbr::renderer {

void CostModelSettings::validate() const {
  if (minFrames < 1) throw RequestError("cost model: min frames must be >= 1");
  if (warmupFrames < 0) throw RequestError("cost model: warm-up frames must be >= 0");
  if (staleFrames < 1) throw RequestError("cost model: stale frames must be >= 1");
  if (!(weight > 0.0 && weight <= 1.0)) throw RequestError("cost model: weight must be in (0, 1]");
  if (sizeLimit < 1) throw RequestError("cost model: size limit must be >= 1");
}

MethodCostModel::MethodCostModel(const CostModelSettings& settings) : settings_(settings) { settings_.validate(); }

const MethodCostModel::Entry* MethodCostModel::find(Key key, int width, int height) const {
  for (const Entry& e : entries_)
    if (e.key == key && e.width == width && e.height == height) return &e;
  return nullptr;
}

MethodCostModel::Entry& MethodCostModel::entry(Key key, int width, int height) {
  ++uses_;
  for (Entry& e : entries_)
    if (e.key == key && e.width == width && e.height == height) {
      e.lastUse = uses_;
      return e;
    }
  std::size_t sizes = 0;
  auto oldest = entries_.end();
  for (auto it = entries_.begin(); it != entries_.end(); ++it) {
    if (!(it->key == key)) continue;
    ++sizes;
    if (oldest == entries_.end() || it->lastUse < oldest->lastUse) oldest = it;
  }
  if (sizes >= settings_.sizeLimit) entries_.erase(oldest);
  Entry e;
  e.key = key;
  e.warmupLeft = settings_.warmupFrames;
  e.width = width;
  e.height = height;
  e.lastUse = uses_;
  entries_.push_back(e);
  return entries_.back();
}

// The plain mean of the first 1 / weight measurements, then the exponential average: the first
// measurement alone does not stand for the method as an exponential average started at it would.
double MethodCostModel::blend(double mean, double measured, std::int64_t count) const {
  const double w = std::max(settings_.weight, 1.0 / static_cast<double>(count));
  return mean + w * (measured - mean);
}

void MethodCostModel::recordFrame(Method method, int width, int height, int ensembles, double seconds,
                                  IpbrEstimator estimator) {
  APBR_CHECK(ensembles >= 1 && std::isfinite(seconds) && seconds >= 0.0,
             "cost model: a frame adds ensembles in a finite time >= 0");
  const Key key = keyOf(method, estimator);
  // The others at this size age: one not measured for staleFrames of them goes back to the
  // prior (unknown), and starts with its warm-up again when it is next used.
  for (Entry& other : entries_) {
    if (other.key == key || other.width != width || other.height != height) continue;
    if (++other.othersSince < settings_.staleFrames) continue;
    other.frames = 0;
    other.secondsPerEnsemble = 0.0;
    other.warmupLeft = settings_.warmupFrames;
  }
  Entry& e = entry(key, width, height);
  e.othersSince = 0;
  if (e.warmupLeft > 0) {
    --e.warmupLeft;
    return;
  }
  ++e.frames;
  e.secondsPerEnsemble = blend(e.secondsPerEnsemble, seconds / ensembles, e.frames);
}

void MethodCostModel::markChange(Method method, IpbrEstimator estimator) {
  const Key key = keyOf(method, estimator);
  for (Entry& e : entries_)
    if (e.key == key) e.warmupLeft = settings_.warmupFrames;
}

void MethodCostModel::recordRmse(Method method, int width, int height, double rmse, int accumulated,
                                 IpbrEstimator estimator) {
  APBR_CHECK(accumulated >= 1 && std::isfinite(rmse) && rmse >= 0.0, "cost model: an RMSE estimate of >= 1 ensembles");
  Entry& e = entry(keyOf(method, estimator), width, height);
  const double c = rmse * std::sqrt(static_cast<double>(accumulated));
  // The estimates of one still period are themselves running means: the exponential weight
  // keeps a change of scene (a TF, the estimator) from being outvoted by the old ones for long.
  e.rmseConstant = e.rmseConstant ? e.rmseConstant.value() + settings_.weight * (c - e.rmseConstant.value()) : c;
}

std::optional<double> MethodCostModel::secondsPerEnsemble(Method method, int width, int height,
                                                          IpbrEstimator estimator) const {
  const Entry* e = find(keyOf(method, estimator), width, height);
  if (!e || e->frames < settings_.minFrames) return std::nullopt;
  return e->secondsPerEnsemble;
}

std::optional<double> MethodCostModel::rmseConstant(Method method, int width, int height,
                                                    IpbrEstimator estimator) const {
  const Entry* e = find(keyOf(method, estimator), width, height);
  if (!e) return std::nullopt;
  return e->rmseConstant;
}

std::optional<int> MethodCostModel::ensemblesToTarget(Method method, int width, int height, const QualityTarget& target,
                                                      int methodEnsembles, IpbrEstimator estimator) const {
  double n = target.maxEnsembles;
  if (target.ensembles > 0) n = std::min(n, static_cast<double>(target.ensembles));
  if (target.rmse > 0.0) {
    const std::optional<double> c = rmseConstant(method, width, height, estimator);
    if (!c) return std::nullopt;
    // RMSE(N) = c / sqrt(N) <= rmse from N = (c / rmse)^2 on; an estimator without variance
    // (c = 0: expected I-PBR on a volume-only scene) is done with its first ensemble.
    const double need = std::max(1.0, std::ceil((*c / target.rmse) * (*c / target.rmse)));
    n = std::min(n, need);
  }
  if (n > methodEnsembles) return std::nullopt;
  return static_cast<int>(std::max(1.0, n));
}

std::optional<double> MethodCostModel::predictSeconds(Method method, int width, int height, const QualityTarget& target,
                                                      int methodEnsembles, IpbrEstimator estimator) const {
  const std::optional<double> perEnsemble = secondsPerEnsemble(method, width, height, estimator);
  const std::optional<int> n = ensemblesToTarget(method, width, height, target, methodEnsembles, estimator);
  if (!perEnsemble || !n) return std::nullopt;
  return *n * *perEnsemble;
}

} // namespace apbr::renderer
