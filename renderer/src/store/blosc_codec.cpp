#include "store/blosc_codec.hpp"

#include "apbr/renderer/errors.hpp"

#include <blosc.h>

namespace apbr::renderer::store {

static_assert(bloscOverhead == BLOSC_MAX_OVERHEAD);

std::string bloscCodecName(Compressor compressor) {
  switch (compressor) {
  case Compressor::BloscLz4: return "lz4";
  case Compressor::BloscZstd: return "zstd";
  case Compressor::None: break;
  }
  throwInvariant("compressor != None", __FILE__, __LINE__, "no Blosc codec for Compressor::None");
}

void requireBloscCodec(Compressor compressor) {
  if (compressor == Compressor::None) return;
  const std::string name = bloscCodecName(compressor);
  if (blosc_compname_to_compcode(name.c_str()) < 0)
    throw RequestError("this build of Blosc cannot compress with '" + name + "' (it has: " + blosc_list_compressors() + ")");
}

std::size_t bloscCompress(Compressor compressor, int level, std::size_t typeSize, std::span<const std::byte> in,
                          std::span<std::byte> out) {
  APBR_CHECK(out.size() >= in.size() + bloscOverhead, "Blosc output buffer must allow for the worst case");
  APBR_CHECK(in.size() <= static_cast<std::size_t>(BLOSC_MAX_BUFFERSIZE), "chunk too large for Blosc");
  const std::string name = bloscCodecName(compressor);
  // blocksize 0: Blosc picks it; one internal thread: the writer parallelises over chunks.
  const int n = blosc_compress_ctx(level, BLOSC_SHUFFLE, typeSize, in.size(), in.data(), out.data(), out.size(),
                                   name.c_str(), 0, 1);
  // With the worst-case output size Blosc cannot run out of room, so any n <= 0 is a defect.
  APBR_CHECK(n > 0, "blosc_compress_ctx failed with " + std::to_string(n));
  return static_cast<std::size_t>(n);
}

void bloscDecompress(std::span<const std::byte> in, std::span<std::byte> out, const std::filesystem::path& file) {
  const std::string where = "chunk '" + file.string() + "'";
  if (in.size() < BLOSC_MIN_HEADER_LENGTH)
    throw DataError(where + " is " + std::to_string(in.size()) + " bytes, too short for a Blosc header (truncated?)");
  std::size_t nbytes = 0;
  if (blosc_cbuffer_validate(in.data(), in.size(), &nbytes) != 0)
    throw DataError(where + " has a corrupt Blosc header or is truncated (header sizes do not fit the file)");
  std::size_t cbytes = 0;
  std::size_t blocksize = 0;
  blosc_cbuffer_sizes(in.data(), &nbytes, &cbytes, &blocksize);
  std::size_t typesize = 0;
  int flags = 0;
  blosc_cbuffer_metainfo(in.data(), &typesize, &flags);
  int version = 0;
  int versionlz = 0;
  blosc_cbuffer_versions(in.data(), &version, &versionlz);
  if (version < 1 || version > BLOSC_VERSION_FORMAT)
    throw DataError(where + " has Blosc format version " + std::to_string(version) + ", which this build cannot read");
  if (nbytes != out.size())
    throw DataError(where + ": its Blosc header says " + std::to_string(nbytes) + " bytes uncompressed, but a chunk is " +
                    std::to_string(out.size()));
  if (cbytes != in.size())
    throw DataError(where + ": its Blosc header says " + std::to_string(cbytes) + " bytes compressed, but the file holds " +
                    std::to_string(in.size()) + " (truncated or corrupt)");
  // Blosc divides by these and trusts a plain-copy flag; a corrupt header must not reach it.
  if (typesize < 1 || blocksize < 1)
    throw DataError(where + " has a corrupt Blosc header (type size or block size is zero)");
  if ((flags & BLOSC_MEMCPYED) != 0 && cbytes != nbytes + BLOSC_MAX_OVERHEAD)
    throw DataError(where + " has a corrupt Blosc header (plain-copy flag with a compressed size)");
  const int n = blosc_decompress_ctx(in.data(), out.data(), out.size(), 1);
  if (n < 0 || static_cast<std::size_t>(n) != out.size())
    throw DataError(where + " is corrupt: Blosc decompression failed (code " + std::to_string(n) + ")");
}

} // namespace apbr::renderer::store
