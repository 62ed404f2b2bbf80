/* Serial C reference for the bench's single kernels, run beside JAX by
 * experiments/benchmarks/c_ratios.py so that both are timed on the machine in the same state.
 *
 * Reads one binary input file (see c_ratios.py: header of doubles, then positions, volumes
 * and the field f), prints a JSON object of median milliseconds and the neighbour-pair count,
 * and writes the density sum, the Laplacian and the matvec (3 x n doubles) to OUTPUT for the
 * comparison with JAX's. Kernels, all float64 on one core:
 *   neighbor_list:     cell list by counting sort (cells of side >= the cutoff); particles
 *                      in cell order scan their 3 x 3 cells as runs of the cell order (3
 *                      away from periodic sides), periodic images as shifts of x_i, hits
 *                      kept without a branch, written into K padded slots (sentinel n);
 *   density_sum:       rho_i = m_i W(0) + sum_j m_j W(r_ij), Wendland C2 in 2-D;
 *   laplacian:         the plain Morris Laplacian sum_j V_j F_ij (f_i - f_j) with the pair
 *                      geometry recomputed, F_ij = 2 r dW/dr / (r^2 + eta^2);
 *   laplacian_matvec:  y_i = d_i x_i + sum_k a_ik x_j with a_ik the Laplacian's pair
 *                      coefficients and d_i = -sum_k a_ik (so y = -Laplacian of x).
 * Build: gcc -O3 -march=native [-ffast-math] -o kernels kernels.c -lm (c_ratios.py builds both
 * and takes the faster per kernel: fast-math vectorises the pair sums' reductions, 1.5-2x, and
 * slows the neighbour scan, 1.3x); run: kernels INPUT REPEATS OUTPUT
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

typedef struct {
  int n, k, nx, ny, periodic[2];
  double lower[2], length[2], cutoff, h, eta2, mass;
} Problem;

static double now_ms(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return 1e3 * t.tv_sec + 1e-6 * t.tv_nsec;
}

static int compare_double(const void *a, const void *b) {
  double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}

static double median(double *t, int n) {
  qsort(t, n, sizeof(double), compare_double);
  return n % 2 ? t[n / 2] : 0.5 * (t[n / 2 - 1] + t[n / 2]);
}

/* Minimum image for |d| < 1.5 L (any pair of positions inside the box). */
static inline double min_image(const Problem *p, int axis, double d) {
  if (p->periodic[axis]) {
    double length = p->length[axis], half = 0.5 * length;
    d = d > half ? d - length : (d < -half ? d + length : d);
  }
  return d;
}

/* |x_i - x_j|^2 with the minimum image on periodic axes. */
static inline double pair_r2(const Problem *p, const double *x, int i, int j) {
  double dx = min_image(p, 0, x[2 * i] - x[2 * j]);
  double dy = min_image(p, 1, x[2 * i + 1] - x[2 * j + 1]);
  return dx * dx + dy * dy;
}

/* Wendland C2 in 2-D: W = a (1 - q/2)^4 (1 + 2q), dW/dr = -5 a q (1 - q/2)^3 / h, q < 2. */
static inline double wendland(double r, double h) {
  double q = r / h, a = 7.0 / (4.0 * M_PI * h * h);
  if (q >= 2.0) return 0.0;
  double s = 1.0 - 0.5 * q;
  return a * s * s * s * s * (1.0 + 2.0 * q);
}

static inline double wendland_dr(double r, double h) {
  double q = r / h, a = 7.0 / (4.0 * M_PI * h * h);
  if (q >= 2.0) return 0.0;
  double s = 1.0 - 0.5 * q;
  return -5.0 * a * q * s * s * s / h;
}

/* Morris pair coefficient V_j F_ij, F_ij = 2 r dW/dr / (r^2 + eta^2). */
static inline double morris_coefficient(const Problem *p, double r2, double volume_j) {
  double r = sqrt(r2);
  return volume_j * 2.0 * r * wendland_dr(r, p->h) / (r2 + p->eta2);
}

/* The cell g (one coordinate) of a 3 x 3 block on the given axis, wrapped on a periodic axis
 * with the shift of i's position that goes with the wrap; -1 beyond a bounded side. */
static inline int block_cell(const Problem *p, int axis, int g, double *shift) {
  int cells = axis ? p->ny : p->nx;
  *shift = 0.0;
  if (!p->periodic[axis]) return g < 0 || g >= cells ? -1 : g;
  *shift = g < 0 ? p->length[axis] : (g >= cells ? -p->length[axis] : 0.0);
  return (g + cells) % cells;
}

/* Scratch of the cell list, allocated once: cell of each particle, cell starts, particles in
 * cell order. */
typedef struct {
  int *cell, *start, *sorted, *fill;
  double *xs; /* positions in cell order: the scan reads them contiguously */
  int *hits;  /* one particle's candidates, n + 1 slots */
} CellList;

static void neighbor_list(const Problem *p, const double *x, CellList *c, int *nbr, int *count) {
  int n = p->n, cells = p->nx * p->ny;
  double side[2] = {p->length[0] / p->nx, p->length[1] / p->ny}, r2max = p->cutoff * p->cutoff;
  memset(c->start, 0, (cells + 1) * sizeof(int));
  for (int i = 0; i < n; i++) {
    int cx = (int)floor((x[2 * i] - p->lower[0]) / side[0]);
    int cy = (int)floor((x[2 * i + 1] - p->lower[1]) / side[1]);
    cx = cx < 0 ? 0 : (cx >= p->nx ? p->nx - 1 : cx);
    cy = cy < 0 ? 0 : (cy >= p->ny ? p->ny - 1 : cy);
    c->cell[i] = cx * p->ny + cy;
    c->start[c->cell[i] + 1]++;
  }
  for (int q = 0; q < cells; q++) c->start[q + 1] += c->start[q];
  memcpy(c->fill, c->start, cells * sizeof(int));
  for (int i = 0; i < n; i++) {
    int s = c->fill[c->cell[i]]++;
    c->sorted[s] = i;
    c->xs[2 * s] = x[2 * i];
    c->xs[2 * s + 1] = x[2 * i + 1];
  }
  /* particles in cell order (their candidates stay in cache); every candidate is written to
   * the hit buffer and the count advances on a hit: no branch on the distance test */
  for (int q = 0; q < cells; q++) {
    /* the block's cells as ranges of the cell order, each with the shift of i's position
     * that takes a cell across a periodic side next to i's: no minimum image per candidate */
    int cx = q / p->ny, cy = q % p->ny, begin[9], end[9], nb = 0;
    double shift[9][2];
    for (int ox = -1; ox <= 1; ox++) {
      double sx, sy;
      int gx = block_cell(p, 0, cx + ox, &sx);
      if (gx < 0) continue;
      for (int oy = -1; oy <= 1; oy++) {
        int gy = block_cell(p, 1, cy + oy, &sy);
        if (gy < 0) continue;
        int g = gx * p->ny + gy;
        /* a cell that continues the previous range (same shift): one longer range, so the
         * scan below runs over 3 ranges instead of 9 short ones away from periodic sides */
        if (nb > 0 && end[nb - 1] == c->start[g] && shift[nb - 1][0] == sx &&
            shift[nb - 1][1] == sy) {
          end[nb - 1] = c->start[g + 1];
          continue;
        }
        shift[nb][0] = sx;
        shift[nb][1] = sy;
        begin[nb] = c->start[g];
        end[nb++] = c->start[g + 1];
      }
    }
    for (int t = c->start[q]; t < c->start[q + 1]; t++) {
      int i = c->sorted[t], m = 0;
      double xi = c->xs[2 * t], yi = c->xs[2 * t + 1];
      for (int b = 0; b < nb; b++) {
        double xb = xi + shift[b][0], yb = yi + shift[b][1];
        for (int s = begin[b]; s < end[b]; s++) {
          double dx = xb - c->xs[2 * s], dy = yb - c->xs[2 * s + 1];
          c->hits[m] = c->sorted[s];
          m += (dx * dx + dy * dy < r2max) & (s != t);
        }
      }
      int kept = m < p->k ? m : p->k;
      int *row = nbr + (size_t)i * p->k;
      memcpy(row, c->hits, kept * sizeof(int));
      for (int s = kept; s < p->k; s++) row[s] = n;
      count[i] = kept;
    }
  }
}

static void density_sum(const Problem *p, const double *x, const int *nbr, const int *count,
                        double *rho) {
  double self = p->mass * wendland(0.0, p->h);
  for (int i = 0; i < p->n; i++) {
    double sum = self;
    for (int s = 0; s < count[i]; s++) {
      int j = nbr[(size_t)i * p->k + s];
      sum += p->mass * wendland(sqrt(pair_r2(p, x, i, j)), p->h);
    }
    rho[i] = sum;
  }
}

static void laplacian(const Problem *p, const double *x, const int *nbr, const int *count,
                      const double *volume, const double *f, double *out) {
  for (int i = 0; i < p->n; i++) {
    double sum = 0.0;
    for (int s = 0; s < count[i]; s++) {
      int j = nbr[(size_t)i * p->k + s];
      sum += morris_coefficient(p, pair_r2(p, x, i, j), volume[j]) * (f[i] - f[j]);
    }
    out[i] = sum;
  }
}

/* x has n + 1 entries, x[n] = 0 (the padded slots' sentinel index is n). */
static void matvec(const Problem *p, const int *nbr, const double *diagonal, const double *a,
                   const double *x, double *y) {
  for (int i = 0; i < p->n; i++) {
    double sum = diagonal[i] * x[i];
    const int *row = nbr + (size_t)i * p->k;
    const double *ai = a + (size_t)i * p->k;
    for (int s = 0; s < p->k; s++) sum += ai[s] * x[row[s]]; /* x[n] = 0: padded slots */
    y[i] = sum;
  }
}

int main(int argc, char **argv) {
  if (argc != 4) {
    fprintf(stderr, "usage: %s INPUT REPEATS OUTPUT\n", argv[0]);
    return 2;
  }
  FILE *in = fopen(argv[1], "rb");
  if (!in) {
    perror(argv[1]);
    return 1;
  }
  double head[14];
  if (fread(head, sizeof(double), 14, in) != 14) return 1;
  Problem p = {(int)head[0], (int)head[1], (int)head[2], (int)head[3], {(int)head[4], (int)head[5]},
               {head[6], head[7]}, {head[8], head[9]}, head[10], head[11], head[12], head[13]};
  int n = p.n, k = p.k, repeats = atoi(argv[2]), cells = p.nx * p.ny;
  double *x = malloc(2 * n * sizeof(double)), *volume = malloc(n * sizeof(double));
  double *f = malloc((n + 1) * sizeof(double)), *out = malloc(3 * n * sizeof(double));
  double *diagonal = malloc(n * sizeof(double)), *a = malloc((size_t)n * k * sizeof(double));
  double *t = malloc(repeats * sizeof(double));
  int *nbr = malloc((size_t)n * k * sizeof(int)), *count = malloc(n * sizeof(int));
  CellList c = {malloc(n * sizeof(int)), malloc((cells + 1) * sizeof(int)), malloc(n * sizeof(int)),
                malloc(cells * sizeof(int)), malloc(2 * n * sizeof(double)),
                malloc((n + 1) * sizeof(int))};
  if (fread(x, sizeof(double), 2 * n, in) != (size_t)2 * n ||
      fread(volume, sizeof(double), n, in) != (size_t)n ||
      fread(f, sizeof(double), n, in) != (size_t)n)
    return 1;
  fclose(in);
  f[n] = 0.0;
  double ms[4];
  for (int r = 0; r < repeats; r++) {
    double t0 = now_ms();
    neighbor_list(&p, x, &c, nbr, count);
    t[r] = now_ms() - t0;
  }
  ms[0] = median(t, repeats);
  for (int r = 0; r < repeats; r++) {
    double t0 = now_ms();
    density_sum(&p, x, nbr, count, out);
    t[r] = now_ms() - t0;
  }
  ms[1] = median(t, repeats);
  for (int r = 0; r < repeats; r++) {
    double t0 = now_ms();
    laplacian(&p, x, nbr, count, volume, f, out + n);
    t[r] = now_ms() - t0;
  }
  ms[2] = median(t, repeats);
  /* matvec coefficients: the Laplacian's pair coefficients, zero in padded slots */
  long pairs = 0;
  for (int i = 0; i < n; i++) {
    double d = 0.0;
    for (int s = 0; s < k; s++) {
      double coeff = 0.0;
      if (s < count[i]) {
        int j = nbr[(size_t)i * k + s];
        coeff = morris_coefficient(&p, pair_r2(&p, x, i, j), volume[j]);
      }
      a[(size_t)i * k + s] = coeff;
      d -= coeff;
    }
    diagonal[i] = d;
    pairs += count[i];
  }
  for (int r = 0; r < repeats; r++) {
    double t0 = now_ms();
    matvec(&p, nbr, diagonal, a, f, out + 2 * n);
    t[r] = now_ms() - t0;
  }
  ms[3] = median(t, repeats);
  FILE *result = fopen(argv[3], "wb");
  if (!result || fwrite(out, sizeof(double), 3 * n, result) != (size_t)3 * n) return 1;
  fclose(result);
  printf("{\"neighbor_list_ms\": %.4f, \"density_sum_ms\": %.4f, \"laplacian_ms\": %.4f, "
         "\"laplacian_matvec_ms\": %.4f, \"pairs\": %ld}\n",
         ms[0], ms[1], ms[2], ms[3], pairs);
  return 0;
}
