// NIfTI-1 files (.nii, and .nii.gz when the input starts with gzip's magic): openInputVolume
// throws DataError or RequestError for every bad header (through niftilib's reader) and never
// reads outside its buffers.
#include "volume_reader.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const bool gzip = size >= 2 && data[0] == 0x1f && data[1] == 0x8b;
  const auto file = apbr::fuzz::scratchDir() / (gzip ? "input.nii.gz" : "input.nii");
  apbr::fuzz::writeFile(file, apbr::fuzz::asText(data, size));
  apbr::fuzz::openAndReadVolume(file);
  return 0;
}
