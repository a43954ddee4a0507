// Ceres Solver peer for `facesolve bench solver`: reads a problem file written by
// src/bench/chain.rs or src/bench/ba.rs, solves it with DOGLEG + SPARSE_NORMAL_CHOLESKY and
// prints one JSON line: iterations, initial/final cost, solver seconds, termination.
// `--linear-solver sparse_schur` (or dense_schur) switches to Ceres's Schur solvers.
// The cost functions are analytic, mirroring the Rust ones formula for formula.
#include <ceres/ceres.h>
#include <ceres/rotation.h>

#include <Eigen/Dense>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <memory>
#include <string>
#include <vector>

namespace {

// r = M x + beta x^3 - y
class ChainData : public ceres::CostFunction {
 public:
  ChainData(const std::vector<double>* m, double beta, const double* y, int n)
      : m_(m), beta_(beta), y_(y, y + n), n_(n) {
    set_num_residuals(n);
    mutable_parameter_block_sizes()->push_back(n);
  }
  bool Evaluate(double const* const* p, double* r, double** jac) const override {
    const double* x = p[0];
    for (int k = 0; k < n_; ++k) {
      double s = 0;
      for (int c = 0; c < n_; ++c) s += (*m_)[k * n_ + c] * x[c];
      r[k] = s + beta_ * x[k] * x[k] * x[k] - y_[k];
    }
    if (jac && jac[0]) {
      for (int i = 0; i < n_ * n_; ++i) jac[0][i] = (*m_)[i];
      for (int k = 0; k < n_; ++k) jac[0][k * n_ + k] += 3 * beta_ * x[k] * x[k];
    }
    return true;
  }

 private:
  const std::vector<double>* m_;
  double beta_;
  std::vector<double> y_;
  int n_;
};

// r = w d + delta sin(d), d = x1 - x0
class ChainCoupling : public ceres::CostFunction {
 public:
  ChainCoupling(double w, double delta, int n) : w_(w), delta_(delta), n_(n) {
    set_num_residuals(n);
    mutable_parameter_block_sizes()->push_back(n);
    mutable_parameter_block_sizes()->push_back(n);
  }
  bool Evaluate(double const* const* p, double* r, double** jac) const override {
    for (int k = 0; k < n_; ++k) {
      double d = p[1][k] - p[0][k];
      r[k] = w_ * d + delta_ * std::sin(d);
      double dr = w_ + delta_ * std::cos(d);
      for (int b = 0; b < 2; ++b) {
        if (jac && jac[b]) {
          double* j = jac[b] + k * n_;
          for (int c = 0; c < n_; ++c) j[c] = 0;
          j[k] = b == 0 ? -dr : dr;
        }
      }
    }
    return true;
  }

 private:
  double w_, delta_;
  int n_;
};

Eigen::Matrix3d Skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d s;
  s << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return s;
}

Eigen::Matrix3d Rodrigues(const Eigen::Vector3d& r) {
  double th = r.norm();
  Eigen::Matrix3d k = Skew(r);
  if (th < 1e-12) return Eigen::Matrix3d::Identity() + k;
  return Eigen::Matrix3d::Identity() + k * (std::sin(th) / th) + k * k * ((1 - std::cos(th)) / (th * th));
}

// Reprojection, same model and analytic Jacobian as src/bench/ba.rs.
class Reprojection : public ceres::SizedCostFunction<2, 6, 3> {
 public:
  Reprojection(double f, double u, double v) : f_(f), u_(u), v_(v) {}
  bool Evaluate(double const* const* p, double* res, double** jac) const override {
    Eigen::Vector3d r(p[0][0], p[0][1], p[0][2]);
    Eigen::Vector3d x(p[1][0], p[1][1], p[1][2]);
    Eigen::Matrix3d rot = Rodrigues(r);
    Eigen::Vector3d xc = rot * x + Eigen::Vector3d(p[0][3], p[0][4], p[0][5]);
    if (xc.z() <= 0) return false;
    res[0] = f_ * xc.x() / xc.z() - u_;
    res[1] = f_ * xc.y() / xc.z() - v_;
    if (!jac) return true;
    double iz = 1 / xc.z();
    Eigen::Matrix<double, 2, 3> dq;
    dq << f_ * iz, 0, -f_ * xc.x() * iz * iz, 0, f_ * iz, -f_ * xc.y() * iz * iz;
    if (jac[0]) {
      double th2 = r.squaredNorm();
      Eigen::Matrix3d drot;
      if (th2 < 1e-16) {
        drot = -Skew(x);
      } else {
        drot = -rot * Skew(x) * (r * r.transpose() + (rot.transpose() - Eigen::Matrix3d::Identity()) * Skew(r)) / th2;
      }
      Eigen::Matrix<double, 2, 3> a = dq * drot;
      for (int k = 0; k < 2; ++k)
        for (int c = 0; c < 3; ++c) {
          jac[0][k * 6 + c] = a(k, c);
          jac[0][k * 6 + 3 + c] = dq(k, c);
        }
    }
    if (jac[1]) {
      Eigen::Matrix<double, 2, 3> a = dq * rot;
      for (int k = 0; k < 2; ++k)
        for (int c = 0; c < 3; ++c) jac[1][k * 3 + c] = a(k, c);
    }
    return true;
  }

 private:
  double f_, u_, v_;
};

[[noreturn]] void Fail(const std::string& msg) {
  std::cerr << "ceres_harness: " << msg << "\n";
  std::exit(2);
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) Fail("usage: ceres_harness PROBLEM_FILE [--max-iterations N] [--function-tolerance T] [--linear-solver sparse_schur] ...");
  ceres::Solver::Options options;
  options.minimizer_type = ceres::TRUST_REGION;
  options.trust_region_strategy_type = ceres::DOGLEG;
  options.dogleg_type = ceres::TRADITIONAL_DOGLEG;
  options.linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
  options.num_threads = 2;
  for (int i = 2; i + 1 < argc; i += 2) {
    std::string k = argv[i];
    if (k == "--linear-solver") {
      // SPARSE_SCHUR with Ceres's automatic elimination ordering (the points for "ba").
      std::string v = argv[i + 1];
      if (v == "sparse_normal_cholesky") options.linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
      else if (v == "sparse_schur") options.linear_solver_type = ceres::SPARSE_SCHUR;
      else if (v == "dense_schur") options.linear_solver_type = ceres::DENSE_SCHUR;
      else Fail("unknown linear solver " + v);
      continue;
    }
    double v = std::atof(argv[i + 1]);
    if (k == "--max-iterations") options.max_num_iterations = static_cast<int>(v);
    else if (k == "--function-tolerance") options.function_tolerance = v;
    else if (k == "--gradient-tolerance") options.gradient_tolerance = v;
    else if (k == "--parameter-tolerance") options.parameter_tolerance = v;
    else if (k == "--threads") options.num_threads = static_cast<int>(v);
    else Fail("unknown option " + k);
  }
  std::ifstream in(argv[1]);
  if (!in) Fail(std::string(argv[1]) + ": cannot open");
  std::string kind;
  in >> kind;
  ceres::Problem problem;
  std::vector<double> m, params;
  if (kind == "chain") {
    long frames;
    int n;
    double beta, w, delta;
    in >> frames >> n >> beta >> w >> delta;
    m.resize(n * n);
    for (auto& v : m) in >> v;
    std::vector<double> y(frames * n);
    for (auto& v : y) in >> v;
    params.resize(frames * n);
    for (auto& v : params) in >> v;
    if (!in) Fail(std::string(argv[1]) + ": truncated chain file");
    for (long f = 0; f < frames; ++f) {
      problem.AddParameterBlock(&params[f * n], n);
    }
    for (long f = 0; f < frames; ++f) {
      problem.AddResidualBlock(new ChainData(&m, beta, &y[f * n], n), nullptr, &params[f * n]);
      if (f > 0) problem.AddResidualBlock(new ChainCoupling(w, delta, n), nullptr, &params[(f - 1) * n], &params[f * n]);
    }
  } else if (kind == "ba") {
    long nc, np, no;
    double focal;
    in >> nc >> np >> no >> focal;
    params.resize(nc * 6 + np * 3);
    for (auto& v : params) in >> v;
    double* cams = params.data();
    double* pts = params.data() + nc * 6;
    for (long c = 0; c < nc; ++c) problem.AddParameterBlock(cams + 6 * c, 6);
    for (long p = 0; p < np; ++p) problem.AddParameterBlock(pts + 3 * p, 3);
    for (long i = 0; i < no; ++i) {
      long c, p;
      double u, v;
      in >> c >> p >> u >> v;
      if (!in || c < 0 || c >= nc || p < 0 || p >= np) Fail(std::string(argv[1]) + ": bad observation row");
      problem.AddResidualBlock(new Reprojection(focal, u, v), nullptr, cams + 6 * c, pts + 3 * p);
    }
    problem.SetParameterBlockConstant(cams);
  } else {
    Fail(std::string(argv[1]) + ": unknown problem kind '" + kind + "'");
  }
  ceres::Solver::Summary summary;
  ceres::Solve(options, &problem, &summary);
  // CERES_HARNESS_FULL_REPORT=1 prints Ceres's per-stage timings, for profiling comparisons.
  if (std::getenv("CERES_HARNESS_FULL_REPORT")) std::cerr << summary.FullReport() << "\n";
  else std::cerr << summary.BriefReport() << "\n";
  std::printf(
      "{\"iterations\": %d, \"initial_cost\": %.17e, \"final_cost\": %.17e, \"seconds\": %.9f, \"termination\": \"%s\"}\n",
      summary.num_successful_steps + summary.num_unsuccessful_steps, summary.initial_cost, summary.final_cost,
      summary.total_time_in_seconds, ceres::TerminationTypeToString(summary.termination_type));
  return 0;
}
