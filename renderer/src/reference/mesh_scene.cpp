#include "reference/mesh_scene.hpp"

#include "apbr/renderer/errors.hpp"

#include <embree3/rtcore.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <type_traits>

namespace apbr::renderer::reference {

namespace {

struct DeviceRelease {
  void operator()(RTCDevice d) const { rtcReleaseDevice(d); }
};
struct SceneRelease {
  void operator()(RTCScene s) const { rtcReleaseScene(s); }
};
struct GeometryRelease {
  void operator()(RTCGeometry g) const { rtcReleaseGeometry(g); }
};
using DeviceHandle = std::unique_ptr<RTCDeviceTy, DeviceRelease>;
using SceneHandle = std::unique_ptr<RTCSceneTy, SceneRelease>;
using GeometryHandle = std::unique_ptr<RTCGeometryTy, GeometryRelease>;

void checkDevice(RTCDevice device, const char* what) {
  const RTCError e = rtcGetDeviceError(device);
  if (e != RTC_ERROR_NONE) throw InvariantError(std::string("Embree failed in ") + what + " (error " + std::to_string(static_cast<int>(e)) + ")");
}

struct RawHit {
  std::uint32_t mesh;
  std::uint32_t primitive;
  auto operator<=>(const RawHit&) const = default;
};

/// Embree's way of giving a filter callback per-ray state: a context struct that starts with
/// RTCIntersectContext, passed to rtcIntersect1 and cast back in the callback.
struct HitCollector {
  RTCIntersectContext context;
  std::vector<RawHit>* hits;
};
static_assert(std::is_standard_layout_v<HitCollector>, "the context must be the first member");

/// Records every candidate hit and rejects it (valid = 0), so traversal goes on and reports
/// every triangle along the ray instead of only the nearest.
void collectAndReject(const RTCFilterFunctionNArguments* args) {
  auto* collector = reinterpret_cast<HitCollector*>(args->context);
  for (unsigned i = 0; i < args->N; ++i) {
    if (args->valid[i] == 0) continue;
    collector->hits->push_back({RTCHitN_geomID(args->hit, args->N, i), RTCHitN_primID(args->hit, args->N, i)});
    args->valid[i] = 0;
  }
}

} // namespace

struct MeshScene::Impl {
  const std::vector<TriangleMesh>& meshes;
  DeviceHandle device;
  SceneHandle scene;
  bool empty = true;
  double scale = 1.0; // extent of the scene's bounding box: the unit of the duplicate tolerance
};

MeshScene::MeshScene(const std::vector<TriangleMesh>& meshes) : impl_(std::make_unique<Impl>(meshes)) {
  for (std::size_t m = 0; m < meshes.size(); ++m) {
    const TriangleMesh& mesh = meshes[m];
    const std::string name = "mesh " + std::to_string(m) + (mesh.name.empty() ? "" : " '" + mesh.name + "'");
    if (!(mesh.opacity >= 0.0f && mesh.opacity <= 1.0f)) throw RequestError(name + ": opacity outside [0, 1]");
    for (int c = 0; c < 3; ++c)
      if (!(mesh.colour[c] >= 0.0f && mesh.colour[c] <= 1.0f)) throw RequestError(name + ": colour outside [0, 1]");
    for (const glm::vec3& p : mesh.positions)
      if (!std::isfinite(p.x) || !std::isfinite(p.y) || !std::isfinite(p.z))
        throw RequestError(name + ": non-finite vertex position");
    for (const glm::uvec3& t : mesh.triangles)
      if (t.x >= mesh.positions.size() || t.y >= mesh.positions.size() || t.z >= mesh.positions.size())
        throw RequestError(name + ": triangle index out of range");
  }
  if (meshes.size() > std::numeric_limits<std::uint32_t>::max() - 1) throw RequestError("too many meshes");

  glm::dvec3 lo(std::numeric_limits<double>::infinity()), hi(-std::numeric_limits<double>::infinity());
  for (const TriangleMesh& mesh : meshes)
    if (!mesh.triangles.empty())
      for (const glm::vec3& p : mesh.positions) {
        lo = glm::min(lo, glm::dvec3(p));
        hi = glm::max(hi, glm::dvec3(p));
      }
  impl_->empty = !(lo.x <= hi.x);
  if (impl_->empty) return;
  impl_->scale = std::max(glm::length(hi - lo), glm::length(glm::max(glm::abs(lo), glm::abs(hi))));
  if (!(impl_->scale > 0.0)) impl_->scale = 1.0;

  impl_->device.reset(rtcNewDevice(nullptr));
  if (!impl_->device) throw InvariantError("Embree: cannot create a device");
  impl_->scene.reset(rtcNewScene(impl_->device.get()));
  checkDevice(impl_->device.get(), "rtcNewScene");
  // Robust traversal: no hit is lost to fast-but-inexact arithmetic at triangle edges. Medium
  // build quality: no spatial splits, so a triangle sits in one leaf (duplicates are removed
  // anyway).
  rtcSetSceneFlags(impl_->scene.get(), RTC_SCENE_FLAG_ROBUST);
  rtcSetSceneBuildQuality(impl_->scene.get(), RTC_BUILD_QUALITY_MEDIUM);
  for (std::size_t m = 0; m < meshes.size(); ++m) {
    const TriangleMesh& mesh = meshes[m];
    if (mesh.triangles.empty()) continue;
    GeometryHandle geometry(rtcNewGeometry(impl_->device.get(), RTC_GEOMETRY_TYPE_TRIANGLE));
    checkDevice(impl_->device.get(), "rtcNewGeometry");
    auto* vertices = static_cast<float*>(rtcSetNewGeometryBuffer(geometry.get(), RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3,
                                                                 3 * sizeof(float), mesh.positions.size()));
    auto* indices = static_cast<unsigned*>(rtcSetNewGeometryBuffer(geometry.get(), RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3,
                                                                   3 * sizeof(unsigned), mesh.triangles.size()));
    checkDevice(impl_->device.get(), "rtcSetNewGeometryBuffer");
    for (std::size_t i = 0; i < mesh.positions.size(); ++i)
      for (int c = 0; c < 3; ++c) vertices[3 * i + c] = mesh.positions[i][c];
    for (std::size_t i = 0; i < mesh.triangles.size(); ++i)
      for (int c = 0; c < 3; ++c) indices[3 * i + c] = mesh.triangles[i][c];
    rtcSetGeometryIntersectFilterFunction(geometry.get(), collectAndReject);
    rtcCommitGeometry(geometry.get());
    rtcAttachGeometryByID(impl_->scene.get(), geometry.get(), static_cast<unsigned>(m));
    checkDevice(impl_->device.get(), "rtcAttachGeometryByID");
  }
  rtcCommitScene(impl_->scene.get());
  checkDevice(impl_->device.get(), "rtcCommitScene");
}

MeshScene::~MeshScene() = default;

bool MeshScene::empty() const { return impl_->empty; }

void MeshScene::intersectAll(const Ray& ray, double tMax, std::vector<MeshHit>& hits) const {
  hits.clear();
  if (impl_->empty || !(tMax > 0.0)) return;
  std::vector<RawHit> raw;
  HitCollector collector{{}, &raw};
  rtcInitIntersectContext(&collector.context);
  RTCRayHit rayHit{};
  rayHit.ray.org_x = static_cast<float>(ray.origin.x);
  rayHit.ray.org_y = static_cast<float>(ray.origin.y);
  rayHit.ray.org_z = static_cast<float>(ray.origin.z);
  rayHit.ray.dir_x = static_cast<float>(ray.direction.x);
  rayHit.ray.dir_y = static_cast<float>(ray.direction.y);
  rayHit.ray.dir_z = static_cast<float>(ray.direction.z);
  rayHit.ray.tnear = 0.0f;
  // A little beyond tMax: Embree works in float; the exact cut is made below in double.
  rayHit.ray.tfar = static_cast<float>(tMax * (1.0 + 1e-5) + 1e-6 * impl_->scale);
  rayHit.ray.mask = 0xFFFFFFFFu;
  rayHit.ray.flags = 0;
  rayHit.hit.geomID = RTC_INVALID_GEOMETRY_ID;
  rayHit.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
  rtcIntersect1(impl_->scene.get(), &collector.context, &rayHit);

  std::sort(raw.begin(), raw.end());
  raw.erase(std::unique(raw.begin(), raw.end()), raw.end());
  for (const RawHit& r : raw) {
    const TriangleMesh& mesh = impl_->meshes[r.mesh];
    const glm::uvec3 tri = mesh.triangles[r.primitive];
    const glm::dvec3 v0(mesh.positions[tri.x]), v1(mesh.positions[tri.y]), v2(mesh.positions[tri.z]);
    const glm::dvec3 n = glm::cross(v1 - v0, v2 - v0);
    const double denominator = glm::dot(n, ray.direction);
    if (denominator == 0.0 || !std::isfinite(denominator)) continue; // parallel in double: no crossing
    // The ray meets the triangle's plane at t = n.(v0 - o) / n.d; Embree has decided that the
    // point is inside the triangle, this only removes its float rounding from t.
    const double t = glm::dot(n, v0 - ray.origin) / denominator;
    if (!std::isfinite(t) || t < 0.0 || t > tMax) continue;
    hits.push_back({t, glm::normalize(n), r.mesh, r.primitive});
  }
  std::sort(hits.begin(), hits.end(), [](const MeshHit& a, const MeshHit& b) {
    if (a.t != b.t) return a.t < b.t;
    if (a.mesh != b.mesh) return a.mesh < b.mesh;
    return a.primitive < b.primitive;
  });
  // Two triangles of one mesh met at the same point are one surface crossing (the ray passes
  // through their shared edge or vertex); count it once.
  const double tolerance = 1e-9 * impl_->scale;
  std::size_t kept = 0;
  for (std::size_t i = 0; i < hits.size(); ++i) {
    bool duplicate = false;
    for (std::size_t k = kept; k-- > 0 && hits[i].t - hits[k].t <= tolerance;)
      if (hits[k].mesh == hits[i].mesh) {
        duplicate = true;
        break;
      }
    if (!duplicate) hits[kept++] = hits[i];
  }
  hits.resize(kept);
}

} // namespace apbr::renderer::reference
