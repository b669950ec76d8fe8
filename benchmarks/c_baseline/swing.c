/* Hand-written scalar C baseline of the swing loop: the same semi-implicit Euler update,
 * gain-scheduled PD torque, hip check and per-height crossing detection as
 * compassgait.step.swing_update (track_convergence off), one swing after another.
 *
 * Input (binary, little-endian float64): header [n, k, n_sect] then params
 * [m, mh, L, b, g, dt, clearance, max_updates], bounds [n_sect-1], heights [k],
 * then per swing: q_post[4], alpha_des, kp[n_sect], kd[n_sect].
 * Prints: swings, total updates, seconds, checksum. Build: cc -O2 -o swing swing.c -lm
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + 1e-9 * t.tv_nsec;
}

int main(int argc, char **argv) {
    if (argc < 2) { fprintf(stderr, "usage: swing input.bin\n"); return 2; }
    FILE *f = fopen(argv[1], "rb");
    if (!f) { perror("open"); return 2; }
    double hdr[3], prm[8];
    if (fread(hdr, 8, 3, f) != 3 || fread(prm, 8, 8, f) != 8) return 3;
    long n = (long)hdr[0]; int k = (int)hdr[1], ns = (int)hdr[2];
    double *bounds = malloc(8 * (ns - 1)), *h = malloc(8 * k);
    if (fread(bounds, 8, ns - 1, f) != (size_t)(ns - 1) || fread(h, 8, k, f) != (size_t)k) return 3;
    int rec = 5 + 2 * ns;
    double *items = malloc(8 * rec * n);
    if (fread(items, 8, rec * n, f) != (size_t)(rec * n)) return 3;
    fclose(f);
    double m = prm[0], mh = prm[1], L = prm[2], b = prm[3], g = prm[4], dt = prm[5];
    double clear = prm[6]; long nmax = (long)prm[7];
    double m1 = m + mh / 2, l1 = L, lc1 = L - b * m / m1, lc2 = L - lc1;
    double I = m * (b - lc2) * (b - lc2) + 0.5 * mh * lc2 * lc2, m2 = m1;
    char *res = malloc(k);
    long total = 0; double checksum = 0;
    double t0 = now();
    for (long i = 0; i < n; i++) {
        double *it = items + rec * i;
        double th1 = it[0], th2 = it[1], w1 = it[2], w2 = it[3], ad = it[4];
        double *kp = it + 5, *kd = it + 5 + ns;
        double yprev = L * sin(th1) + L * sin(th1 + th2);
        int open = 0;
        for (int j = 0; j < k; j++) { res[j] = (L * sin(th1) <= h[j]); open += !res[j]; }
        double epos = 0, eneg = 0, vmax = w1;
        long nn = 0;
        while (open > 0 && nn < nmax) {
            double alpha = th2 - M_PI, r = alpha / ad;
            int s = 0;
            for (int j = 0; j < ns - 1; j++) s += bounds[j] < r;
            double tau = kp[s] * (ad - alpha) - kd[s] * w2;
            double c2 = cos(th2), s2 = sin(th2), c1 = cos(th1), c12 = cos(th1 + th2);
            double d11 = m1 * lc1 * lc1 + m2 * (l1 * l1 + lc2 * lc2 + 2 * l1 * lc2 * c2) + 2 * I;
            double d12 = m2 * (lc2 * lc2 + l1 * lc2 * c2) + I, d22 = m2 * lc2 * lc2 + I;
            double h1 = -m2 * l1 * lc2 * s2 * w2 * w2 - 2 * m2 * l1 * lc2 * s2 * w2 * w1;
            double h2 = m2 * l1 * lc2 * s2 * w1 * w1;
            double p1 = (m1 * lc1 + m2 * l1) * g * c1 + m2 * lc2 * g * c12, p2 = m2 * lc2 * g * c12;
            double a2 = (d11 * (tau - h2 - p2) + d12 * (h1 + p1)) / (d11 * d22 - d12 * d12);
            double a1 = -(d12 * a2 + h1 + p1) / d11;
            w1 += a1 * dt; w2 += a2 * dt;
            double work = tau * w2 * dt;
            th1 += w1 * dt; th2 += w2 * dt;
            if (work > 0) epos += work; else eneg += work;
            if (w1 > vmax) vmax = w1;
            nn++;
            double hip = L * sin(th1), fx = L * cos(th1) + L * cos(th1 + th2);
            double fy = hip + L * sin(th1 + th2);
            for (int j = 0; j < k; j++) {
                if (res[j]) continue;
                if (hip <= h[j] || (fy <= h[j] && h[j] < yprev && fx > clear)) {
                    res[j] = 1; open--; checksum += nn + epos - eneg + fx + w1 + w2 + vmax;
                }
            }
            yprev = fy;
        }
        total += nn;
    }
    double t1 = now();
    printf("%ld %ld %.6f %.10g\n", n, total, t1 - t0, checksum);
    return 0;
}
