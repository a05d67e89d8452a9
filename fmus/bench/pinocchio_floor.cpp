// Pinocchio's own C++ cost for the observer's model terms, the floor of `bench`'s model_terms section:
// per sample p = M(q) dq (crba) and beta = g(q) - C(q, dq)^T dq (computeCoriolisMatrix, computeGeneralizedGravity),
// on a model saved by pinocchio's Python bindings (Model.saveToText). Built by analysis/bench.py against the
// headers and libraries of the `pin` wheel.
//
// usage: pinocchio_floor MODEL.txt N Q.bin V.bin OUT.bin
//   Q.bin, V.bin: N x nv float64 (row-major); OUT.bin receives p then beta of the first sample (2 nv float64);
//   stdout: "<microseconds per sample> <checksum>"
#include <pinocchio/multibody.hpp>
#include <pinocchio/serialization.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/rnea.hpp>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <vector>

static std::vector<double> read(const char *path, size_t n) {
    std::vector<double> x(n);
    FILE *f = std::fopen(path, "rb");
    if (!f || std::fread(x.data(), sizeof(double), n, f) != n) {
        std::fprintf(stderr, "cannot read %zu values from %s\n", n, path);
        std::exit(2);
    }
    std::fclose(f);
    return x;
}

int main(int argc, char **argv) {
    if (argc != 6) {
        std::fprintf(stderr, "usage: %s MODEL.txt N Q.bin V.bin OUT.bin\n", argv[0]);
        return 2;
    }
    pinocchio::Model model;
    model.loadFromText(argv[1]);
    pinocchio::Data data(model);
    const long N = std::atol(argv[2]);
    const int n = model.nv;
    const std::vector<double> qs = read(argv[3], N * n), vs = read(argv[4], N * n);
    Eigen::VectorXd q(n), v(n), p(n), beta(n), first(2 * n);
    double sink = 0.0;
    const auto t0 = std::chrono::steady_clock::now();
    for (long k = 0; k < N; ++k) {
        q = Eigen::Map<const Eigen::VectorXd>(&qs[k * n], n);
        v = Eigen::Map<const Eigen::VectorXd>(&vs[k * n], n);
        pinocchio::crba(model, data, q);  // the upper triangle of M
        data.M.triangularView<Eigen::StrictlyLower>() = data.M.transpose().triangularView<Eigen::StrictlyLower>();
        p.noalias() = data.M * v;
        pinocchio::computeCoriolisMatrix(model, data, q, v);
        beta = pinocchio::computeGeneralizedGravity(model, data, q);
        beta.noalias() -= data.C.transpose() * v;
        if (k == 0) first << p, beta;
        sink += p[0] + beta[n - 1];
    }
    const auto t1 = std::chrono::steady_clock::now();
    FILE *f = std::fopen(argv[5], "wb");
    if (!f || std::fwrite(first.data(), sizeof(double), 2 * n, f) != size_t(2 * n)) return 2;
    std::fclose(f);
    std::printf("%.6f %.17g\n", std::chrono::duration<double>(t1 - t0).count() / N * 1e6, sink);
    return 0;
}
