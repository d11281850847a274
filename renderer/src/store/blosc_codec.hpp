#pragma once
// The Blosc side of chunk encoding. Only the context (_ctx) entry points are used: they keep no
// global state, so any number of threads may compress and decompress at once.
#include "apbr/renderer/zarr_store.hpp"

#include <cstddef>
#include <filesystem>
#include <span>
#include <string>

namespace apbr::renderer::store {

/// Blosc's worst-case growth of a buffer (BLOSC_MAX_OVERHEAD, checked in the .cpp): a chunk that
/// does not compress is stored as a plain copy behind a 16-byte header.
inline constexpr std::size_t bloscOverhead = 16;

/// The Blosc codec name ("lz4", "zstd") for a compressor other than None.
std::string bloscCodecName(Compressor compressor);
/// Throws RequestError if this build of Blosc cannot write `compressor`.
void requireBloscCodec(Compressor compressor);

/// Compresses `in` (elements of `typeSize` bytes, byte shuffle) into `out`, which must hold
/// in.size() + bloscOverhead bytes; returns the compressed size.
std::size_t bloscCompress(Compressor compressor, int level, std::size_t typeSize, std::span<const std::byte> in,
                          std::span<std::byte> out);

/// Decompresses the Blosc buffer `in`, read from `file`, into `out`, which must be exactly the
/// decompressed size. The header is checked against in.size() and out.size() before Blosc
/// touches the data, so a truncated or corrupt chunk is a DataError naming `file`, not an over-read.
void bloscDecompress(std::span<const std::byte> in, std::span<std::byte> out, const std::filesystem::path& file);

} // namespace apbr::renderer::store
