// The store's group attributes (.zattrs, which hold the DatasetInfo) on a real small store:
// ZarrStore throws DataError for every inconsistent or hostile description; when it accepts one,
// a brick and its range can be read.
#include "fuzz_support.hpp"

#include "apbr/renderer/errors.hpp"

#include "apbr/renderer/memory_dataset.hpp"
#include "apbr/renderer/zarr_store.hpp"

namespace {

std::filesystem::path storePath() { return apbr::fuzz::scratchDir() / "seed.zarr"; }

} // namespace

// A 6x5x4 float32 field and a uint16 field over two steps, bricks of 4: edge bricks on every axis.
extern "C" int LLVMFuzzerInitialize(int*, char***) {
  using namespace apbr::renderer;
  DatasetInfo info;
  info.name = "fuzz";
  info.grid.dims = {6, 5, 4};
  info.fields = {FieldInfo{.name = "density", .type = ScalarType::Float32},
                 FieldInfo{.name = "label", .type = ScalarType::UInt16}};
  info.timeValues = {0.0, 1.0};
  info.brickSize = 4;
  MemoryDataset data(info);
  for (std::int64_t z = 0; z < 4; ++z)
    for (std::int64_t y = 0; y < 5; ++y)
      for (std::int64_t x = 0; x < 6; ++x)
        for (std::int64_t t = 0; t < 2; ++t) {
          data.set(0, t, {x, y, z}, 0.1 * static_cast<double>(x + y + z + t));
          data.set(1, t, {x, y, z}, static_cast<double>((x * y + z) % 7));
        }
  StoreWriteOptions options;
  options.threads = 1;
  ZarrStoreWriter writer(storePath(), info, options);
  for (std::size_t field = 0; field < 2; ++field)
    for (std::int64_t t = 0; t < 2; ++t) writer.writeStep(field, t, *data.slabReader(field, t));
  writer.commit();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace apbr::renderer;
  apbr::fuzz::writeFile(storePath() / ".zattrs", apbr::fuzz::asText(data, size));
  try {
    const ZarrStore store(storePath());
    const DatasetInfo& info = store.info();
    if (info.fields.empty() || info.stepCount() < 1) apbr::fuzz::fail("a store without fields or steps opened");
    const Index3 last{0, 0, 0};
    for (std::size_t field = 0; field < info.fields.size(); ++field) {
      (void)store.readBrick(field, info.stepCount() - 1, last);
      (void)store.brickRange(field, 0, last);
    }
  } catch (const DataError&) {
  }
  return 0;
}
