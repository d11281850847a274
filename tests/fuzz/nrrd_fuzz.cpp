// NRRD headers (attached or detached data, raw or gzip encodings, file lists): openInputVolume
// throws DataError or RequestError for every bad header and never reads outside its buffers.
// A detached header may name "data.raw" beside it: a small file of bytes is there for it.
#include "volume_reader.hpp"

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  std::string bytes(4096, '\0');
  for (std::size_t i = 0; i < bytes.size(); ++i) bytes[i] = static_cast<char>(i * 37 + 11);
  apbr::fuzz::writeFile(apbr::fuzz::scratchDir() / "data.raw", bytes);
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const auto file = apbr::fuzz::scratchDir() / "input.nrrd";
  apbr::fuzz::writeFile(file, apbr::fuzz::asText(data, size));
  apbr::fuzz::openAndReadVolume(file);
  return 0;
}
