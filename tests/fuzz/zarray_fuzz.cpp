// Zarr v2 array metadata (.zarray) as the store reader validates it: ZarrArray throws DataError
// for anything it does not support, and what it accepts has a positive shape and chunks.
#include "fuzz_support.hpp"

#include "apbr/renderer/errors.hpp"

#include "store/zarr_array.hpp"

#include <vector>

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace apbr::renderer;
  const auto dir = apbr::fuzz::scratchDir() / "array";
  std::filesystem::create_directories(dir);
  apbr::fuzz::writeFile(dir / ".zarray", apbr::fuzz::asText(data, size));
  try {
    const store::ZarrArray array(dir);
    if (array.shape().size() != array.chunks().size()) apbr::fuzz::fail("shape and chunks differ in rank");
    for (std::size_t i = 0; i < array.shape().size(); ++i)
      if (array.shape()[i] < 0 || array.chunks()[i] < 1) apbr::fuzz::fail("a negative shape or empty chunk");
    const std::vector<std::int64_t> origin(array.chunks().size(), 0);
    (void)array.chunkFile(origin);
  } catch (const DataError&) {
  }
  return 0;
}
