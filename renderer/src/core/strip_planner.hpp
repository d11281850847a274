#pragma once
// The heights of I-PBR strips sized by their time (issue 16): a strip of rows is the slice of the
// GL turn (the GL back end's IpbrPass) and of the CPU turn (the CPU back end's castRays, a strip
// of whole tile rows), so a frame sharing the context or the thread pool hands it over about
// every `deadline` seconds, whatever its rows cost. Rows cost what their rays do (background
// rows next to nothing, rows through the volume most), so strips equal in pixels are not equal
// in time; this keeps the cost of each band of rows as measured (seconds per band of one pixel
// group of rows, or of one tile row) and fills the next strip with bands until their predicted
// cost reaches the deadline. No GL and no threads here: the back end measures, this plans, and a
// test can plan with any costs.
#include <algorithm>
#include <cstdint>
#include <vector>

namespace apbr::renderer {

class StripPlanner {
public:
  /// `deadlineSeconds` > 0: the time a strip should take; `groupRows` > 0: the rows of one band
  /// (a strip is whole bands, the last cut by the image).
  StripPlanner(double deadlineSeconds, int groupRows) : deadline_(deadlineSeconds), group_(groupRows) {}

  double deadline() const { return deadline_; }

  /// Starts planning an image of this size: the bands' costs of the last image of the same size
  /// are kept (a view that moves changes them a little, and each strip measured overwrites its
  /// bands); moving frames are smaller than still ones, so two sizes alternate: the last two are
  /// kept. A size not kept starts with estimates from the other size's costs scaled to it (the
  /// same view at another resolution costs about the same a pixel, row for row, up to the level
  /// of detail, which the correction below learns), each band taking the costliest pixel of the
  /// rows it covers there.
  void begin(int width, int height) {
    if (profiles_[0].width == width && profiles_[0].height == height) return;
    std::swap(profiles_[0], profiles_[1]);
    if (profiles_[0].width == width && profiles_[0].height == height) return;
    const auto count = static_cast<std::size_t>(bands(height));
    Profile fresh{width, height, std::vector<double>(count, -1.0), std::vector<double>(count, -1.0)};
    const Profile& other = profiles_[1];
    for (int b = 0; b < bands(height) && other.height > 0; ++b) {
      const int bandRows = rowsOf(b, height);
      // The other size's rows this band covers, [lo, hi).
      const auto lo = static_cast<int>(std::int64_t{b} * group_ * other.height / height);
      const auto hi = static_cast<int>(std::max<std::int64_t>(
          lo + 1, (std::int64_t{b * group_ + bandRows} * other.height + height - 1) / height));
      double perPixel = -1.0;
      for (int o = lo / group_; o * group_ < std::min(hi, other.height); ++o) {
        const double cost = other.predicted(o);
        if (cost >= 0.0) perPixel = std::max(perPixel, cost / (double(rowsOf(o, other.height)) * other.width));
      }
      if (perPixel >= 0.0) fresh.estimate[static_cast<std::size_t>(b)] = perPixel * bandRows * width;
    }
    profiles_[0] = std::move(fresh);
  }

  /// Rows of the strip that starts at row `y` (a multiple of the band height): at least one band,
  /// then bands while their predicted costs stay within the deadline. A band measured at this
  /// size is predicted at its cost; one not measured yet at its estimate times the largest ratio
  /// of measured to estimated cost seen at this size (at least 1), or without an estimate at the
  /// costliest band measured here. A strip that reaches into bands not measured at this size is
  /// at most twice the rows of the last strip measured here (one band at first), so that a cheap
  /// top of the image (background) or an estimate from another level of detail cannot make a
  /// strip many times the deadline.
  int rows(int y) const {
    const Profile& p = profiles_[0];
    const int first = y / group_, count = bands(p.height);
    const int cap = p.lastRows > 0 ? 2 * p.lastRows : group_;
    double sum = 0.0;
    int b = first;
    for (; b < count; ++b) {
      const double cost = p.predicted(b);
      const bool measuredHere = p.bandSeconds[static_cast<std::size_t>(b)] >= 0.0;
      if (b > first && (cost < 0.0 || sum + cost > deadline_)) break;
      if (b > first && !measuredHere && (b - first + 1) * group_ > cap) break;
      sum += std::max(cost, 0.0);
    }
    return std::max(b - first, 1) * group_;
  }

  /// A strip of `rows` rows from `y` took `seconds`: spread over its bands in proportion to
  /// their estimates where every band has one (and the strip's ratio to their sum corrects the
  /// other estimates), else by their rows.
  void measured(int y, int rows, double seconds) {
    Profile& p = profiles_[0];
    const int last = std::min(y + rows, p.height);
    if (last <= y) return;
    seconds = std::max(seconds, 0.0);
    double estimated = 0.0;
    for (int b = y / group_; b * group_ < last; ++b) {
      const double e = p.estimate[static_cast<std::size_t>(b)];
      estimated = e > 0.0 && estimated >= 0.0 ? estimated + e : -1.0;
    }
    for (int b = y / group_; b * group_ < last; ++b) {
      const auto i = static_cast<std::size_t>(b);
      const double cost = estimated > 0.0 ? seconds * p.estimate[i] / estimated
                                          : seconds * rowsOf(b, p.height) / static_cast<double>(last - y);
      p.bandSeconds[i] = cost;
      p.costliestBand = std::max(p.costliestBand, cost);
    }
    if (estimated > 0.0) p.correction = std::max(p.correction, seconds / estimated);
    p.lastRows = last - y;
  }

private:
  struct Profile {
    int width = 0, height = 0;
    std::vector<double> bandSeconds; // measured here; < 0: not yet
    std::vector<double> estimate;    // from the other size; < 0: none
    double costliestBand = 0.0;      // of those measured here
    double correction = 1.0;         // the largest measured / estimate here, at least 1
    int lastRows = 0;                // of the last strip measured here
    /// A band's predicted seconds; < 0: nothing to predict it by.
    double predicted(int b) const {
      const auto i = static_cast<std::size_t>(b);
      if (bandSeconds[i] >= 0.0) return bandSeconds[i];
      if (estimate[i] >= 0.0) return estimate[i] * correction;
      return costliestBand > 0.0 ? costliestBand : -1.0;
    }
  };
  int bands(int height) const { return (height + group_ - 1) / group_; }
  int rowsOf(int band, int height) const { return std::min((band + 1) * group_, height) - band * group_; }

  double deadline_;
  int group_;
  Profile profiles_[2];
};

} // namespace apbr::renderer
