#pragma once
// Streaming input for writing a dataset: a source of z-slabs of one field at one step. Importers
// and the synthetic scene implement it; the store writer pulls one slab of brickSize slices at a
// time, so a step larger than RAM can be written.
#include "apbr/renderer/dataset.hpp"

#include <cstddef>
#include <span>

namespace apbr::renderer {

class SlabReader {
public:
  virtual ~SlabReader() = default;
  virtual ScalarType type() const = 0;
  virtual Index3 dims() const = 0;
  /// Fills `out` with slices [z0, z0 + count) in the stored type, x fastest, then y, then z
  /// (dims[0] * dims[1] * count voxels). Calls come with increasing z0, so a sequential
  /// (gzip) source needs no seeking. Missing voxels are NaN for float fields. Throws DataError on
  /// a truncated or corrupt input.
  virtual void readSlab(std::int64_t z0, std::int64_t count, std::span<std::byte> out) = 0;
};

} // namespace apbr::renderer
