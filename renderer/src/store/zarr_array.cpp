#include "store/zarr_array.hpp"

#include "apbr/renderer/errors.hpp"
#include "store/blosc_codec.hpp"
#include "store/file_io.hpp"
#include "store/store_layout.hpp"

#include <libdeflate.h>

#include <cstdio>
#include <cstring>
#include <memory>

namespace apbr::renderer::store {

nlohmann::json readJsonFile(const std::filesystem::path& file) {
  const std::vector<std::byte> bytes = readFile(file, maxMetadataBytes, "metadata file");
  const auto* begin = reinterpret_cast<const char*>(bytes.data());
  nlohmann::json json = nlohmann::json::parse(begin, begin + bytes.size(), nullptr, /*allow_exceptions=*/false);
  if (json.is_discarded()) throw DataError("metadata file '" + file.string() + "' is not valid JSON");
  return json;
}

void writeJsonFile(const std::filesystem::path& file, const nlohmann::json& json) {
  const std::string text = json.dump(4) + "\n";
  writeFile(file, std::as_bytes(std::span(text.data(), text.size())), "metadata file");
}

std::uint32_t crc32Of(std::span<const std::byte> bytes) {
  return libdeflate_crc32(0, bytes.data(), bytes.size()); // zlib's CRC-32, computed with PCLMUL where present
}

namespace {

void putLittleEndian(std::uint32_t value, std::byte* out) {
  for (int i = 0; i < 4; ++i) out[i] = static_cast<std::byte>((value >> (8 * i)) & 0xffu);
}

std::uint32_t getLittleEndian(const std::byte* in) {
  std::uint32_t value = 0;
  for (int i = 0; i < 4; ++i) value |= static_cast<std::uint32_t>(in[i]) << (8 * i);
  return value;
}

} // namespace

void prependChecksum(std::span<const std::byte> data, std::span<std::byte> out) {
  putLittleEndian(crc32Of(data), out.data());
  std::memcpy(out.data() + checksumBytes, data.data(), data.size());
}

nlohmann::json zarrArrayJson(const std::vector<std::int64_t>& shape, const std::vector<std::int64_t>& chunks,
                             std::string_view dtype, const nlohmann::json& fillValue, Compressor compressor, int level,
                             bool checksum) {
  nlohmann::json codec = nullptr;
  if (compressor != Compressor::None)
    // shuffle 1 is byte shuffle; blocksize 0 lets Blosc choose (numcodecs' defaults).
    codec = {{"id", "blosc"}, {"cname", bloscCodecName(compressor)}, {"clevel", level}, {"shuffle", 1}, {"blocksize", 0}};
  return {{"zarr_format", 2},     {"shape", shape},   {"chunks", chunks},  {"dtype", std::string(dtype)},
          {"compressor", codec},  {"fill_value", fillValue}, {"order", "C"},
          {"filters", checksum ? nlohmann::json::array({{{"id", "crc32"}}}) : nlohmann::json(nullptr)},
          {"dimension_separator", "."}};
}

std::filesystem::path chunkName(std::span<const std::int64_t> index, char separator) {
  std::string name;
  for (std::size_t i = 0; i < index.size(); ++i) {
    if (i) name += separator;
    name += std::to_string(index[i]);
  }
  return name; // with '/' this is a relative path of nested directories, as Zarr's nested layout is
}

std::string formatShape(const std::vector<std::int64_t>& shape) {
  std::string s = "[";
  for (std::size_t i = 0; i < shape.size(); ++i) s += (i ? ", " : "") + std::to_string(shape[i]);
  return s + "]";
}

namespace {

std::vector<std::int64_t> readExtent(const nlohmann::json& meta, const char* key, std::int64_t minimum,
                                     const std::filesystem::path& file) {
  if (!meta.contains(key) || !meta.at(key).is_array())
    throw DataError(quoted(file) + ": '" + key + "' is missing or not an array");
  std::vector<std::int64_t> out;
  for (const auto& v : meta.at(key)) {
    if (!v.is_number_integer() || v.get<std::int64_t>() < minimum)
      throw DataError(quoted(file) + ": '" + key + "' must hold integers >= " + std::to_string(minimum));
    out.push_back(v.get<std::int64_t>());
  }
  return out;
}

} // namespace

ZarrArray::ZarrArray(std::filesystem::path dir) : dir_(std::move(dir)) {
  const std::filesystem::path file = metadataFile();
  const nlohmann::json meta = readJsonFile(file);
  try {
    parse(meta, file);
  } catch (const nlohmann::json::exception& e) { // a member of the wrong JSON type
    throw DataError(quoted(file) + ": malformed array metadata (" + e.what() + ")");
  }
}

void ZarrArray::parse(const nlohmann::json& meta, const std::filesystem::path& file) {
  const std::string where = quoted(file) + ": ";
  if (!meta.is_object()) throw DataError(where + "not a JSON object");
  if (!meta.contains("zarr_format") || meta.at("zarr_format") != 2) throw DataError(where + "zarr_format is not 2");
  shape_ = readExtent(meta, "shape", 0, file);
  chunks_ = readExtent(meta, "chunks", 1, file);
  if (shape_.size() != chunks_.size()) throw DataError(where + "shape and chunks have different lengths");
  if (!meta.contains("dtype") || !meta.at("dtype").is_string())
    throw DataError(where + "dtype is missing or not a string (structured dtypes are not supported)");
  dtype_ = meta.at("dtype").get<std::string>();
  if (meta.value("order", "") != "C") throw DataError(where + "order is not \"C\" (Fortran order is not supported)");
  if (meta.contains("filters") && !meta.at("filters").is_null() &&
      !(meta.at("filters").is_array() && meta.at("filters").empty())) {
    const nlohmann::json& filters = meta.at("filters");
    const bool oneCrc = filters.is_array() && filters.size() == 1 && filters[0].is_object() &&
                        filters[0].value("id", "") == "crc32";
    const std::string location = oneCrc && filters[0].contains("location") && filters[0].at("location").is_string()
                                     ? filters[0].at("location").get<std::string>()
                                     : "start";
    if (!oneCrc || (location != "start" && location != "end"))
      throw DataError(where + "filters are not supported (found " + filters.dump() +
                      "; only one {\"id\": \"crc32\"} is)");
    checksum_ = location == "start" ? Checksum::Start : Checksum::End;
  }
  if (!meta.contains("compressor")) throw DataError(where + "compressor is missing");
  const nlohmann::json& codec = meta.at("compressor");
  if (!codec.is_null()) {
    // Blosc's header says how it was compressed, so any cname and shuffle decodes the same way.
    if (!codec.is_object() || codec.value("id", "") != "blosc")
      throw DataError(where + "compressor " + codec.dump() + " is not supported (only blosc or null)");
    compressed_ = true;
  }
  if (meta.contains("dimension_separator")) {
    const nlohmann::json& sep = meta.at("dimension_separator");
    if (sep == ".") separator_ = '.';
    else if (sep == "/") separator_ = '/';
    else throw DataError(where + "dimension_separator " + sep.dump() + " is not \".\" or \"/\"");
  }
}

void ZarrArray::requireLayout(const std::vector<std::int64_t>& shape, const std::vector<std::int64_t>& chunks) const {
  if (shape_ != shape)
    throw DataError(quoted(metadataFile()) + ": shape " + formatShape(shape_) +
                    " does not match the dataset metadata, which needs " + formatShape(shape));
  if (chunks_ != chunks)
    throw DataError(quoted(metadataFile()) + ": chunks " + formatShape(chunks_) + " are not the expected " +
                    formatShape(chunks));
}

void ZarrArray::requireDtype(std::string_view dtype) const {
  if (dtype_ != dtype)
    throw DataError(quoted(metadataFile()) + ": dtype '" + dtype_ + "' is not the expected '" +
                    std::string(dtype) + "'");
}

std::filesystem::path ZarrArray::chunkFile(std::span<const std::int64_t> index) const {
  return dir_ / chunkName(index, separator_);
}

void ZarrArray::readChunk(std::span<const std::int64_t> index, std::span<std::byte> out) const {
  const std::filesystem::path file = chunkFile(index);
  if (checksum_ == Checksum::None) {
    if (!compressed_) readFileExact(file, out, "chunk");
    else bloscDecompress(readFile(file, out.size() + bloscOverhead, "chunk"), out, file);
    return;
  }
  // Not zeroed first: every byte is read or decompressed into, or the read fails.
  const std::size_t size = out.size() + checksumBytes;
  const auto buffer = std::make_unique_for_overwrite<std::byte[]>(size);
  const std::span<std::byte> decoded(buffer.get(), size);
  if (!compressed_) readFileExact(file, decoded, "chunk");
  else bloscDecompress(readFile(file, size + bloscOverhead, "chunk"), decoded, file);
  const std::size_t at = checksum_ == Checksum::Start ? 0 : out.size();
  const std::size_t dataAt = checksum_ == Checksum::Start ? checksumBytes : 0;
  const auto data = std::span<const std::byte>(decoded.data() + dataAt, out.size());
  const std::uint32_t stored = getLittleEndian(decoded.data() + at);
  const std::uint32_t computed = crc32Of(data);
  if (stored != computed) {
    char detail[64];
    std::snprintf(detail, sizeof detail, "stored %08x, computed %08x", stored, computed);
    throw DataError("chunk " + quoted(file) + " is damaged: its CRC-32 does not match (" + detail + ")");
  }
  std::memcpy(out.data(), data.data(), out.size());
}

} // namespace apbr::renderer::store
