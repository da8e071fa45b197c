// Point IBVS with ViSP's vpServo: the baseline of bench/bench_trees.py (issue 13: "at least 40x
// ViSP"). The same task as vsexp's IBVS case: 4 target points, the current interaction matrix
// (its pseudo-inverse), gain lambda, an episode ends when the feature error's norm falls below
// eterm (normalised image units: eterm_px / f_px) or after niter steps; the camera moves by the
// exponential map of the velocity over one unit time step, as vsexp's motion = "exp".
//
// stdin:  lambda eterm niter B, then 4 target points (X Y Z, world), 4 desired features (x y,
//         normalised), then B start poses of the camera in the world (4x4, row-major).
// stdout: wall cpu steps version  (the wall and CPU seconds of the episodes' loop alone, the
//         steps taken, ViSP's version)
#include <chrono>
#include <cstdio>
#include <ctime>
#include <iostream>
#include <vector>

#include <visp3/core/vpConfig.h>
#include <visp3/core/vpExponentialMap.h>
#include <visp3/core/vpHomogeneousMatrix.h>
#include <visp3/core/vpPoint.h>
#include <visp3/visual_features/vpFeaturePoint.h>
#include <visp3/vs/vpServo.h>

int main() {
  double lambda, eterm;
  long niter, B;
  std::cin >> lambda >> eterm >> niter >> B;
  std::vector<vpPoint> points(4);
  for (auto &p : points) {
    double X, Y, Z;
    std::cin >> X >> Y >> Z;
    p.setWorldCoordinates(X, Y, Z);
  }
  double xd[4], yd[4];
  for (int i = 0; i < 4; ++i) std::cin >> xd[i] >> yd[i];
  std::vector<vpHomogeneousMatrix> starts(B);
  for (auto &T : starts) {
    for (unsigned r = 0; r < 4; ++r)
      for (unsigned c = 0; c < 4; ++c) std::cin >> T[r][c];
  }
  if (!std::cin) {
    std::cerr << "visp_ibvs: malformed input\n";
    return 2;
  }

  long steps = 0;
  auto t0 = std::chrono::steady_clock::now();
  std::clock_t c0 = std::clock();
  for (const auto &wMc0 : starts) {
    vpServo task;
    task.setServo(vpServo::EYEINHAND_CAMERA);
    task.setInteractionMatrixType(vpServo::CURRENT, vpServo::PSEUDO_INVERSE);
    task.setLambda(lambda);
    vpFeaturePoint s[4], sd[4];
    for (int i = 0; i < 4; ++i) {
      sd[i].buildFrom(xd[i], yd[i], 1.0);
      task.addFeature(s[i], sd[i]);
    }
    vpHomogeneousMatrix cMo = wMc0.inverse();
    for (long k = 0; k < niter; ++k) {
      double e2 = 0;
      for (int i = 0; i < 4; ++i) {
        points[i].track(cMo);
        s[i].buildFrom(points[i].get_x(), points[i].get_y(), points[i].get_Z());
        double dx = s[i].get_x() - xd[i], dy = s[i].get_y() - yd[i];
        e2 += dx * dx + dy * dy;
      }
      if (e2 < eterm * eterm) break;
      vpColVector v = task.computeControlLaw();
      cMo = vpExponentialMap::direct(v).inverse() * cMo;
      ++steps;
    }
  }
  double cpu = double(std::clock() - c0) / CLOCKS_PER_SEC;
  double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf("%.9f %.9f %ld %d.%d.%d\n", wall, cpu, steps, VISP_VERSION_MAJOR,
              VISP_VERSION_MINOR, VISP_VERSION_PATCH);
  return 0;
}
