#pragma once
// The shared data sets as the benchmarks import them (../shared/data, its README).
#include "apbr/renderer/importers.hpp"

#include <cstdio>
#include <filesystem>

namespace apbr::bench {

/// The ocean series as one field of 12 monthly steps, with the depth levels of the data's README
/// as the z axis positions (not uniform, so the series is resampled).
inline renderer::ImportRequest oceanImportRequest(const std::filesystem::path& data, const std::filesystem::path& out) {
  renderer::ImportRequest request;
  request.out = out;
  renderer::FieldInput field;
  field.name = "temperature";
  for (int t = 0; t < 12; ++t) {
    char file[64];
    std::snprintf(file, sizeof file, "ocean/ocean_temp_t%02d.nhdr", t);
    field.inputs.push_back((data / file).string());
  }
  request.fields = {field};
  request.axisPositions[2] = {0, 0.1, 0.2, 0.3, 0.5, 0.75, 1, 1.25, 1.5, 2, 2.5, 3, 4, 5, 6, 7, 8, 9, 10};
  return request;
}

} // namespace apbr::bench
