// NRRD (teem's format, https://teem.sourceforge.net/nrrd/format.html): attached and detached
// headers, old NRRD0001 spellings, raw and gzip encodings, one data file, a numbered pattern
// (`data file: quarter.%d 1 93 1`) or a LIST of files.
#include "io/volume_base.hpp"

#include "apbr/renderer/errors.hpp"

#include <algorithm>
#include <bit>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <map>
#include <sstream>

namespace apbr::renderer::io {

namespace {

// A header is text; this bounds how much of a file is taken for one before giving up.
constexpr std::size_t kMaxHeaderBytes = 1 << 20;

std::string trim(std::string_view text) {
  std::size_t b = 0, e = text.size();
  while (b < e && std::isspace(static_cast<unsigned char>(text[b]))) ++b;
  while (e > b && std::isspace(static_cast<unsigned char>(text[e - 1]))) --e;
  return std::string(text.substr(b, e - b));
}

std::vector<std::string> splitWords(const std::string& text) {
  std::istringstream stream(text);
  std::vector<std::string> words;
  for (std::string word; stream >> word;) words.push_back(word);
  return words;
}

struct NrrdHeader {
  std::filesystem::path path;
  std::string name;                          // for messages
  std::map<std::string, std::string> fields; // canonical field name -> value
  std::vector<std::string> listedFiles;      // after `data file: LIST`
  std::int64_t dataOffset = 0;               // attached data: first byte after the blank line
  std::int64_t headerBytes = 0;

  bool has(const std::string& field) const { return fields.count(field) != 0; }
  const std::string& get(const std::string& field) const {
    const auto it = fields.find(field);
    if (it == fields.end()) throw DataError(name + ": the NRRD header has no '" + field + "' field");
    return it->second;
  }
  [[noreturn]] void fail(const std::string& what) const { throw DataError(name + ": " + what); }
};

// Old (NRRD0001..3) spellings of fields that later gained spaces, and the aliases teem accepts.
std::string canonicalField(std::string field) {
  static const std::map<std::string, std::string> aliases{
      {"datafile", "data file"},   {"lineskip", "line skip"},     {"byteskip", "byte skip"},
      {"centerings", "centers"},   {"axismins", "axis mins"},     {"axismaxs", "axis maxs"},
      {"oldmin", "old min"},       {"oldmax", "old max"},         {"spacedirections", "space directions"},
      {"spaceorigin", "space origin"}, {"spacedimension", "space dimension"}, {"sampleunits", "sample units"},
      {"spaceunits", "space units"}};
  std::transform(field.begin(), field.end(), field.begin(), [](unsigned char c) { return std::tolower(c); });
  const auto it = aliases.find(field);
  return it == aliases.end() ? field : it->second;
}

NrrdHeader readHeader(const std::filesystem::path& path) {
  NrrdHeader header;
  header.path = path;
  header.name = displayName(path);
  FilePtr file = openFile(path);
  std::string line;
  std::int64_t offset = 0;
  bool first = true;
  bool inList = false;
  for (;;) {
    line.clear();
    int c = 0;
    while ((c = std::fgetc(file.get())) != EOF && c != '\n') line.push_back(static_cast<char>(c));
    const bool atEnd = c == EOF;
    if (atEnd && line.empty()) break;
    offset += static_cast<std::int64_t>(line.size()) + (atEnd ? 0 : 1);
    if (static_cast<std::size_t>(offset) > kMaxHeaderBytes) header.fail("no end of the NRRD header in its first MiB");
    if (!line.empty() && line.back() == '\r') line.pop_back(); // headers written on Windows
    if (first) {
      if (line.rfind("NRRD", 0) != 0) header.fail("not a NRRD file (it does not start with NRRD000x)");
      first = false;
      continue;
    }
    if (trim(line).empty()) {
      header.dataOffset = offset; // attached data starts here
      break;
    }
    if (inList) { // after `data file: LIST`, every line is a file name
      header.listedFiles.push_back(trim(line));
      continue;
    }
    if (line[0] == '#') continue;
    if (line.find(":=") != std::string::npos) continue; // key/value pairs carry nothing we use
    const auto colon = line.find(": ");
    if (colon == std::string::npos) header.fail("malformed NRRD header line '" + line + "'");
    const std::string field = canonicalField(trim(line.substr(0, colon)));
    const std::string value = trim(line.substr(colon + 2));
    header.fields[field] = value;
    if (field == "data file") {
      const auto words = splitWords(value);
      inList = !words.empty() && words[0] == "LIST";
    }
    if (atEnd) break;
  }
  if (first) header.fail("empty file, not a NRRD header");
  header.headerBytes = offset;
  return header;
}

std::int64_t parseInteger(const NrrdHeader& header, const std::string& field, const std::string& text) {
  std::size_t used = 0;
  long long value = 0;
  try {
    value = std::stoll(text, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used == 0 || used != text.size()) header.fail("'" + field + "' value '" + text + "' is not an integer");
  return value;
}

double parseNumber(const NrrdHeader& header, const std::string& field, const std::string& text) {
  if (text == "nan" || text == "NaN" || text == "NAN") return std::nan("");
  std::size_t used = 0;
  double value = 0.0;
  try {
    value = std::stod(text, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used == 0 || used != text.size()) header.fail("'" + field + "' value '" + text + "' is not a number");
  return value;
}

std::vector<double> parseNumbers(const NrrdHeader& header, const std::string& field, std::size_t count) {
  const auto words = splitWords(header.get(field));
  if (words.size() != count)
    header.fail("'" + field + "' has " + std::to_string(words.size()) + " values, the dimension is " +
                std::to_string(count));
  std::vector<double> values;
  for (const auto& w : words) values.push_back(parseNumber(header, field, w));
  return values;
}

// "(1,0,0) (0,1,0) none" -> one optional vector per axis.
std::vector<std::optional<glm::dvec3>> parseVectors(const NrrdHeader& header, const std::string& field,
                                                    std::size_t count) {
  std::vector<std::optional<glm::dvec3>> vectors;
  const std::string& text = header.get(field);
  std::size_t i = 0;
  while (i < text.size()) {
    if (std::isspace(static_cast<unsigned char>(text[i]))) {
      ++i;
      continue;
    }
    if (text.compare(i, 4, "none") == 0) {
      vectors.emplace_back();
      i += 4;
      continue;
    }
    if (text[i] != '(') header.fail("'" + field + "' is malformed: '" + text + "'");
    const auto close = text.find(')', i);
    if (close == std::string::npos) header.fail("'" + field + "' is malformed: '" + text + "'");
    std::string inner = text.substr(i + 1, close - i - 1);
    std::replace(inner.begin(), inner.end(), ',', ' ');
    const auto words = splitWords(inner);
    if (words.size() != 3) header.fail("'" + field + "' vectors must have 3 components (a 3-D space)");
    vectors.emplace_back(glm::dvec3(parseNumber(header, field, words[0]), parseNumber(header, field, words[1]),
                                    parseNumber(header, field, words[2])));
    i = close + 1;
  }
  if (vectors.size() != count)
    header.fail("'" + field + "' has " + std::to_string(vectors.size()) + " entries, expected " + std::to_string(count));
  return vectors;
}

bool isComponentKind(const std::string& kind) {
  // Kinds whose axis holds several values per sample rather than a position (NRRD spec "kinds").
  static const std::vector<std::string> componentKinds{
      "list",         "point",      "vector",      "covariant-vector", "normal",    "stub",
      "scalar",       "complex",    "2-vector",    "3-color",          "RGB-color", "HSV-color",
      "XYZ-color",    "4-color",    "RGBA-color",  "3-vector",         "3-gradient", "3-normal",
      "4-vector",     "quaternion", "2D-symmetric-matrix", "2D-masked-symmetric-matrix", "2D-matrix",
      "2D-masked-matrix", "3D-symmetric-matrix", "3D-masked-symmetric-matrix", "3D-matrix", "3D-masked-matrix"};
  return std::find(componentKinds.begin(), componentKinds.end(), kind) != componentKinds.end();
}

// The format of a numbered data file name, e.g. "quarter.%d" or "slice%03d.raw".
std::string formatFileName(const NrrdHeader& header, const std::string& pattern, std::int64_t number) {
  const auto percent = pattern.find('%');
  if (percent == std::string::npos || pattern.find('%', percent + 1) != std::string::npos)
    header.fail("data file pattern '" + pattern + "' needs exactly one %d");
  std::size_t end = percent + 1;
  while (end < pattern.size() && (std::isdigit(static_cast<unsigned char>(pattern[end])) || pattern[end] == '0')) ++end;
  if (end >= pattern.size() || (pattern[end] != 'd' && pattern[end] != 'u' && pattern[end] != 'i'))
    header.fail("data file pattern '" + pattern + "' needs a %d conversion");
  const std::string spec = pattern.substr(percent, end - percent) + "lld";
  std::vector<char> buffer(pattern.size() + 32);
  std::snprintf(buffer.data(), buffer.size(), spec.c_str(), static_cast<long long>(number));
  return pattern.substr(0, percent) + buffer.data() + pattern.substr(end + 1);
}

// The data files in order, relative names resolved against the header's folder.
std::vector<std::filesystem::path> dataFiles(const NrrdHeader& header, std::int64_t& subdim, std::int64_t dimension) {
  std::vector<std::filesystem::path> files;
  const auto base = header.path.parent_path();
  auto resolve = [&](const std::string& name) {
    std::filesystem::path p(name);
    return p.is_absolute() ? p : base / p;
  };
  subdim = dimension; // each file holds this many of the (fastest) axes
  const auto words = splitWords(header.get("data file"));
  if (words.empty()) header.fail("'data file' is empty");
  if (words[0] == "LIST") {
    if (words.size() > 2) header.fail("'data file: LIST' takes at most a sub-dimension");
    subdim = words.size() == 2 ? parseInteger(header, "data file", words[1]) : dimension - 1;
    for (const auto& name : header.listedFiles) files.push_back(resolve(name));
    if (files.empty()) header.fail("'data file: LIST' lists no files");
    return files;
  }
  if ((words.size() == 4 || words.size() == 5) && words[0].find('%') != std::string::npos) {
    const std::int64_t first = parseInteger(header, "data file", words[1]);
    const std::int64_t last = parseInteger(header, "data file", words[2]);
    const std::int64_t step = parseInteger(header, "data file", words[3]);
    subdim = words.size() == 5 ? parseInteger(header, "data file", words[4]) : dimension - 1;
    if (step == 0 || (last - first) / step < 0) header.fail("'data file' numbers " + words[1] + " to " + words[2] +
                                                          " by " + words[3] + " give no files");
    for (std::int64_t n = first; step > 0 ? n <= last : n >= last; n += step)
      files.push_back(resolve(formatFileName(header, words[0], n)));
    return files;
  }
  files.push_back(resolve(header.get("data file")));
  return files;
}

// The array the header describes: its element type, the size of each axis and what each axis is.
struct NrrdArray {
  InputType type{};
  std::int64_t dimension = 0;
  std::size_t axisCount = 0; // the dimension, as an index bound
  std::vector<std::int64_t> sizes;
  std::vector<std::string> kinds;                    // empty without a 'kinds' field
  std::vector<std::optional<glm::dvec3>> directions; // empty without 'space directions'
};

NrrdArray readArray(const NrrdHeader& header) {
  NrrdArray array;
  const auto typeName = header.get("type");
  const auto type = parseInputType(typeName);
  if (!type) header.fail("type '" + typeName + "' is not supported (integers of 8 to 64 bits, float, double)");
  array.type = *type;
  array.dimension = parseInteger(header, "dimension", header.get("dimension"));
  if (array.dimension < 2 || array.dimension > 4)
    header.fail("dimension " + std::to_string(array.dimension) + " is not supported (2, 3 or 4)");
  array.axisCount = static_cast<std::size_t>(array.dimension);
  for (double s : parseNumbers(header, "sizes", array.axisCount)) {
    // Bounded before the cast, which is undefined for values beyond int64; from 2^53 on, a
    // double no longer holds every integer anyway (checkedVoxelCount bounds the product).
    if (!(s >= 1) || s != std::floor(s) || s > 9007199254740992.0)
      header.fail("'sizes' must be positive integers below 2^53");
    array.sizes.push_back(static_cast<std::int64_t>(s));
  }
  if (header.has("kinds")) {
    array.kinds = splitWords(header.get("kinds"));
    if (array.kinds.size() != array.axisCount) header.fail("'kinds' has " + std::to_string(array.kinds.size()) + " entries");
  }
  if (header.has("space directions")) array.directions = parseVectors(header, "space directions", array.axisCount);
  return array;
}

// Which axes of the array are x, y, z and which holds the time steps.
struct AxisRoles {
  std::vector<std::size_t> spatial; // the array axes of x, y (and z), in that order
  std::optional<std::size_t> timeAxis;
  Index3 dims{1, 1, 1};
  std::int64_t steps = 1;
};

// A leading component axis of size 1 (or a leading `none` direction) is dropped; more than one
// component is not a scalar volume.
AxisRoles assignAxisRoles(const NrrdHeader& header, const NrrdArray& array) {
  const std::int64_t dimension = array.dimension;
  const auto& sizes = array.sizes;
  const auto& kinds = array.kinds;
  AxisRoles roles;
  std::size_t firstAxis = 0;
  if (dimension == 4 && !kinds.empty() && kinds[0] == "time")
    header.fail("time is the fastest axis (kinds: time ...); steps must be the slowest axis to be read one at a time");
  const bool leadingComponents = (!kinds.empty() && isComponentKind(kinds[0])) ||
                                 (dimension == 4 && !array.directions.empty() && !array.directions[0]);
  if (dimension == 4 && leadingComponents) {
    if (sizes[0] != 1)
      header.fail("axis 0 holds " + std::to_string(sizes[0]) + " values per voxel (" +
                  (kinds.empty() ? std::string("no space direction") : "kind " + kinds[0]) +
                  "); only scalar volumes are supported");
    firstAxis = 1;
  } else if (dimension == 4) {
    roles.timeAxis = 3;
  } else if (leadingComponents && dimension == 3 && sizes[0] != 1) {
    header.fail("axis 0 holds " + std::to_string(sizes[0]) + " values per voxel (kind " + kinds[0] +
                "); only scalar volumes are supported");
  }
  for (std::size_t a = firstAxis; a < array.axisCount && roles.spatial.size() < 3; ++a)
    if (a != roles.timeAxis) roles.spatial.push_back(a);
  if (dimension == 3 && leadingComponents) roles.spatial = {1, 2}; // a 2-D image with one component
  for (std::size_t i = 0; i < roles.spatial.size(); ++i) roles.dims[i] = sizes[roles.spatial[i]];
  roles.steps = roles.timeAxis ? sizes[*roles.timeAxis] : 1;
  return roles;
}

// The per-axis placement fields besides the space directions; each empty when absent.
struct AxisPlacementFields {
  std::vector<double> spacings, mins, maxs;
  std::vector<std::string> centers;
};

AxisPlacementFields readAxisPlacementFields(const NrrdHeader& header, std::size_t axisCount) {
  AxisPlacementFields fields;
  if (header.has("spacings")) fields.spacings = parseNumbers(header, "spacings", axisCount);
  if (header.has("axis mins")) fields.mins = parseNumbers(header, "axis mins", axisCount);
  if (header.has("axis maxs")) fields.maxs = parseNumbers(header, "axis maxs", axisCount);
  if (header.has("centers")) fields.centers = splitWords(header.get("centers"));
  return fields;
}

// One axis without a space direction: the spacing between samples and the first sample's position.
struct AxisSpacing {
  double spacing = 1.0;
  double start = 0.0;
};

// Spacings (and axis mins), else axis mins/maxs, else unit spacing. Cell-centred samples sit half
// a spacing inside the axis's range.
AxisSpacing axisSpacing(const AxisPlacementFields& fields, std::size_t a, std::int64_t size) {
  const auto& spacings = fields.spacings;
  const auto& mins = fields.mins;
  const auto& maxs = fields.maxs;
  const bool cell = a < fields.centers.size() && fields.centers[a] == "cell";
  AxisSpacing axis;
  if (!spacings.empty() && std::isfinite(spacings[a]) && spacings[a] != 0.0) {
    axis.spacing = spacings[a];
    if (!mins.empty() && std::isfinite(mins[a])) axis.start = mins[a] + (cell ? axis.spacing / 2 : 0.0);
  } else if (!mins.empty() && !maxs.empty() && std::isfinite(mins[a]) && std::isfinite(maxs[a]) &&
             maxs[a] != mins[a] && (cell || size > 1)) {
    const double n = static_cast<double>(size);
    axis.spacing = (maxs[a] - mins[a]) / (cell ? n : n - 1);
    axis.start = mins[a] + (cell ? axis.spacing / 2 : 0.0);
  }
  return axis;
}

// Placement: space directions (and origin), else per-axis spacings (axisSpacing); a 'space
// origin' overrides the origin either way.
GridGeometry placeGrid(const NrrdHeader& header, const NrrdArray& array, const AxisRoles& roles,
                       const AxisPlacementFields& fields, std::vector<std::string>& notes) {
  glm::dmat3 axes(1.0);
  glm::dvec3 origin(0.0);
  const bool spaceKnown = !array.directions.empty();
  for (std::size_t i = 0; i < roles.spatial.size(); ++i) {
    const std::size_t a = roles.spatial[i];
    const int column = static_cast<int>(i);
    if (spaceKnown) {
      if (!array.directions[a]) header.fail("spatial axis " + std::to_string(a) + " has no space direction");
      axes[column] = *array.directions[a];
    } else {
      const AxisSpacing axis = axisSpacing(fields, a, array.sizes[a]);
      axes[column] = glm::dvec3(0.0);
      axes[column][column] = axis.spacing;
      origin[column] = axis.start;
    }
  }
  if (spaceKnown && roles.spatial.size() == 2) axes[2] = glm::normalize(glm::cross(axes[0], axes[1]));
  if (header.has("space origin")) {
    const auto o = parseVectors(header, "space origin", 1);
    if (!o[0]) header.fail("'space origin' is none");
    origin = *o[0];
  }
  if (!spaceKnown && fields.spacings.empty() && fields.mins.empty())
    notes.push_back(header.name + ": the header gives no spacing; unit spacing assumed");
  return gridFromAffine(roles.dims, axes, origin, header.name);
}

// One value per step: the time axis's spacing (from its axis min, else 0) where it has one, else
// the step's index.
std::vector<double> timeValues(const AxisRoles& roles, const AxisPlacementFields& fields) {
  const auto& spacings = fields.spacings;
  const auto& mins = fields.mins;
  std::vector<double> values(static_cast<std::size_t>(roles.steps), 0.0);
  for (std::int64_t t = 0; t < roles.steps; ++t) {
    double value = static_cast<double>(t);
    if (roles.timeAxis && !spacings.empty() && std::isfinite(spacings[*roles.timeAxis]) && spacings[*roles.timeAxis] > 0)
      value = (mins.empty() || !std::isfinite(mins[*roles.timeAxis]) ? 0.0 : mins[*roles.timeAxis]) +
              static_cast<double>(t) * spacings[*roles.timeAxis];
    values[static_cast<std::size_t>(t)] = value;
  }
  return values;
}

struct NrrdEncoding {
  bool gzip = false;
  bool swapBytes = false; // the file's byte order is not this machine's
};

NrrdEncoding readEncoding(const NrrdHeader& header, InputType type, std::vector<std::string>& notes) {
  NrrdEncoding result;
  const std::string encoding = header.has("encoding") ? header.get("encoding") : std::string("raw");
  if (encoding == "gzip" || encoding == "gz") result.gzip = true;
  else if (encoding != "raw")
    header.fail("encoding '" + encoding + "' is not supported (raw, gzip)");
  bool bigEndian = std::endian::native == std::endian::big;
  if (inputTypeBytes(type) > 1) {
    if (!header.has("endian")) {
      notes.push_back(header.name + ": no 'endian' field; little-endian assumed");
      bigEndian = false;
    } else {
      const std::string& endian = header.get("endian");
      if (endian != "little" && endian != "big") header.fail("endian '" + endian + "' is not little or big");
      bigEndian = endian == "big";
    }
  }
  result.swapBytes = bigEndian != (std::endian::native == std::endian::big);
  return result;
}

// 'byte skip' (-1: the data is the file's end) and 'line skip', applied to every data file.
struct NrrdSkips {
  std::int64_t bytes = 0;
  std::int64_t lines = 0;
};

NrrdSkips readSkips(const NrrdHeader& header, bool gzip) {
  NrrdSkips skips;
  skips.bytes = header.has("byte skip") ? parseInteger(header, "byte skip", header.get("byte skip")) : 0;
  skips.lines = header.has("line skip") ? parseInteger(header, "line skip", header.get("line skip")) : 0;
  if (skips.bytes < -1) header.fail("'byte skip' must be -1 or more");
  if (skips.bytes == -1 && gzip) header.fail("'byte skip: -1' is only defined for raw encoding");
  if (skips.lines < 0) header.fail("'line skip' must not be negative");
  if (skips.lines > 0 && gzip) header.fail("'line skip' with gzip encoding is not supported");
  return skips;
}

// Where the voxels are: the parts in reading order, and the bytes of every file read (header
// included) for the description.
struct NrrdData {
  std::vector<StreamPart> parts;
  std::int64_t fileBytes = 0;
};

// Attached data: the header's own file, from the blank line on.
NrrdData attachedData(const NrrdHeader& header, bool gzip, std::int64_t byteSkip, std::int64_t dataBytes) {
  NrrdData data;
  data.parts.push_back({header.path, gzip, header.dataOffset, byteSkip, dataBytes});
  data.fileBytes = fileSize(header.path);
  return data;
}

// Detached data: one file, or several that each hold the same number of the fastest axes.
NrrdData detachedData(const NrrdHeader& header, const NrrdArray& array, bool gzip, std::int64_t byteSkip,
                      std::int64_t dataBytes) {
  const std::int64_t dimension = array.dimension;
  NrrdData data;
  data.fileBytes = header.headerBytes;
  std::int64_t subdim = dimension;
  const auto files = dataFiles(header, subdim, dimension);
  if (subdim < 1 || subdim > dimension) header.fail("data file sub-dimension " + std::to_string(subdim) + " is out of range");
  std::int64_t perFile = static_cast<std::int64_t>(inputTypeBytes(array.type));
  for (std::int64_t a = 0; a < subdim; ++a) perFile *= array.sizes[static_cast<std::size_t>(a)];
  if (perFile * static_cast<std::int64_t>(files.size()) != dataBytes)
    header.fail(std::to_string(files.size()) + " data files of " + std::to_string(perFile) + " bytes each do not make the " +
                std::to_string(dataBytes) + " bytes the sizes need");
  for (std::size_t i = 0; i < files.size(); ++i) {
    StreamPart part{files[i], gzip, 0, byteSkip, perFile};
    std::int64_t size = 0;
    try {
      size = fileSize(files[i]);
    } catch (const DataError& e) {
      header.fail(std::string("data file ") + std::to_string(i + 1) + " of " + std::to_string(files.size()) + ": " + e.what());
    }
    data.fileBytes += size;
    data.parts.push_back(part);
  }
  return data;
}

// Line skips count newline characters in the file: the part's data starts after them.
void skipLines(const NrrdHeader& header, StreamPart& part, std::int64_t lineSkip) {
  FilePtr file = openFile(part.path);
  if (fseeko(file.get(), static_cast<off_t>(part.fileOffset), SEEK_SET) != 0)
    header.fail("cannot seek in " + displayName(part.path));
  std::int64_t lines = 0;
  for (int c = 0; lines < lineSkip && (c = std::fgetc(file.get())) != EOF;) {
    ++part.fileOffset;
    if (c == '\n') ++lines;
  }
  if (lines < lineSkip) header.fail(displayName(part.path) + " has fewer lines than 'line skip' " + std::to_string(lineSkip));
}

// Raw parts: line skips applied, byte skip -1 (the data is the file's end) resolved, and each
// file checked to hold what the header says. Gzip parts are checked as they are decompressed.
void placeRawParts(const NrrdHeader& header, std::vector<StreamPart>& parts, bool gzip, std::int64_t lineSkip) {
  for (auto& part : parts) {
    if (gzip) continue;
    const std::int64_t size = fileSize(part.path);
    if (lineSkip > 0) skipLines(header, part, lineSkip);
    if (part.skip == -1) part.skip = size - part.fileOffset - part.bytes;
    const std::int64_t needed = part.fileOffset + part.skip + part.bytes;
    if (part.skip < 0 || size < needed)
      throw DataError(displayName(part.path) + ": truncated: holds " + std::to_string(size) + " bytes, the header " +
                      header.name + " needs " + std::to_string(needed));
  }
}

std::function<std::unique_ptr<ByteStream>()> streamOpener(std::vector<StreamPart> parts) {
  if (parts.size() == 1) {
    const StreamPart part = parts[0];
    return [part]() -> std::unique_ptr<ByteStream> {
      return part.gzip ? openGzipStream(part.path, part.skip, part.fileOffset)
                       : openRawStream(part.path, part.fileOffset + part.skip);
    };
  }
  return [parts]() { return openConcatenatedStream(parts); };
}

} // namespace

std::unique_ptr<VolumeBase> openNrrdVolume(const std::filesystem::path& path, const ReadOptions& options) {
  const NrrdHeader header = readHeader(path);
  const NrrdArray array = readArray(header);
  const AxisRoles roles = assignAxisRoles(header, array);

  StreamVolumeLayout layout;
  layout.decoder.input = array.type;
  VolumeDescription& description = layout.description;
  description.source = header.name;
  const AxisPlacementFields placement = readAxisPlacementFields(header, array.axisCount);
  description.grid = placeGrid(header, array, roles, placement, description.notes);
  description.timeValues = timeValues(roles, placement);
  if (roles.timeAxis)
    description.notes.push_back(header.name + ": axis 3 (" + std::to_string(roles.steps) + " samples) read as time steps");

  const NrrdEncoding encoding = readEncoding(header, array.type, description.notes);
  layout.decoder.swapBytes = encoding.swapBytes;
  chooseOutput(description, layout.decoder, options);

  const std::int64_t voxels = checkedVoxelCount(roles.dims, roles.steps, inputTypeBytes(array.type), header.name);
  const std::int64_t dataBytes = voxels * static_cast<std::int64_t>(inputTypeBytes(array.type));
  description.voxelBytes = dataBytes;
  const NrrdSkips skips = readSkips(header, encoding.gzip);
  NrrdData data = header.has("data file") ? detachedData(header, array, encoding.gzip, skips.bytes, dataBytes)
                                          : attachedData(header, encoding.gzip, skips.bytes, dataBytes);
  placeRawParts(header, data.parts, encoding.gzip, skips.lines);
  description.fileBytes = data.fileBytes;
  layout.open = streamOpener(std::move(data.parts));
  return makeStreamVolume(std::move(layout));
}

} // namespace apbr::renderer::io
