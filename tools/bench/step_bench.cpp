// Side-by-side timing of one control step: the generated tvude core (C) against Pinocchio
// computing the same model quantities (crba, computeCoriolisMatrix, gravity, and the
// mat-vecs M zd + C z + g, P = M qd, H = -C^T qd + g) for the same chain.
// The chain comes from a text file written by tools/bench_step.py (our loader's numbers), so
// both sides have exactly the same model. Prints the per-step time of each repetition.
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/multibody.hpp>


#include <chrono>
#include <cstdio>
#include <fstream>
#include <vector>

extern "C" {
#include "tvude.h"
}

using namespace pinocchio;

static Model load(const char *path) {
    std::ifstream in(path);
    int n;
    in >> n;
    Model model;
    JointIndex parent = 0;
    Eigen::VectorXd armature(n);
    for (int i = 0; i < n; ++i) {
        int code;
        double ax, ay, az;
        Eigen::Matrix3d R;
        Eigen::Vector3d p, h;
        Eigen::Matrix3d I;
        double m;
        in >> code >> ax >> ay >> az;
        for (int r = 0; r < 3; ++r) for (int c = 0; c < 3; ++c) in >> R(r, c);
        for (int r = 0; r < 3; ++r) in >> p[r];
        in >> m;
        for (int r = 0; r < 3; ++r) in >> h[r];
        for (int r = 0; r < 3; ++r) for (int c = 0; c < 3; ++c) in >> I(r, c);
        in >> armature[i];
        SE3 placement(R, p);
        const std::string name = "j" + std::to_string(i);
        JointIndex id;
        if (code == 0) id = model.addJoint(parent, JointModelRX(), placement, name);
        else if (code == 1) id = model.addJoint(parent, JointModelRY(), placement, name);
        else if (code == 2) id = model.addJoint(parent, JointModelRZ(), placement, name);
        else id = model.addJoint(parent, JointModelRevoluteUnaligned(ax, ay, az), placement, name);
        // inertia given at the joint frame origin (m, h = m c, I about the origin)
        const Eigen::Vector3d c = m > 0 ? Eigen::Vector3d(h / m) : Eigen::Vector3d::Zero();
        const Eigen::Matrix3d Ic = I - m * (c.squaredNorm() * Eigen::Matrix3d::Identity() - c * c.transpose());
        model.appendBodyToJoint(id, Inertia(m, c, Ic), SE3::Identity());
        parent = id;
    }
    model.armature = armature;
    return model;
}

int main(int argc, char **argv) {
    if (argc < 3) return 2;
    Model model = load(argv[1]);
    Data data(model);
    const int reps = std::atoi(argv[2]);
    const int iters = 20000;
    const int n = model.nv;
    if (n != TVUDE_N) return 3;
    Eigen::VectorXd q = Eigen::VectorXd::LinSpaced(n, -0.5, 0.7), qd = Eigen::VectorXd::Ones(n);
    Eigen::VectorXd z = 0.3 * qd, zd = 0.1 * qd, out(n), P(n), H(n);
    static tvude_ctx ctl;
    tvude_init(&ctl);
    double qa[TVUDE_N], qda[TVUDE_N], qr[TVUDE_N], qdr[TVUDE_N], qddr[TVUDE_N], tau[TVUDE_N];
    for (int i = 0; i < n; ++i) {
        qa[i] = q[i]; qda[i] = 0.01 * qd[i]; qr[i] = q[i] - 0.001; qdr[i] = 0.01; qddr[i] = 0.0;
    }
    double sink = 0;
    for (int r = 0; r < reps; ++r) {
        auto t0 = std::chrono::steady_clock::now();
        for (int k = 0; k < iters; ++k) {
            q[0] += 1e-9;
            crba(model, data, q);
            data.M.triangularView<Eigen::StrictlyLower>() =
                data.M.transpose().triangularView<Eigen::StrictlyLower>();
            computeCoriolisMatrix(model, data, q, qd);
            computeGeneralizedGravity(model, data, q);
            out.noalias() = data.M * zd;
            out.noalias() += data.C * z;
            out += data.g;
            P.noalias() = data.M * qd;
            H = data.g;
            H.noalias() -= data.C.transpose() * qd;
            sink += out[1] + P[1] + H[1];
        }
        auto t1 = std::chrono::steady_clock::now();
        for (int k = 0; k < iters; ++k) {
            qa[0] += 1e-9;
            sink += (double)tvude_step(&ctl, qa, qda, qr, qdr, qddr, tau) + tau[1];
        }
        auto t2 = std::chrono::steady_clock::now();
        std::printf("%.3f %.3f\n",
                    std::chrono::duration<double, std::nano>(t2 - t1).count() / iters,
                    std::chrono::duration<double, std::nano>(t1 - t0).count() / iters);
    }
    std::fprintf(stderr, "sink %g\n", sink);
    return 0;
}
