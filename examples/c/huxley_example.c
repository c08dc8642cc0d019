/* Evaluate the force-balance residual of the Huxley MTC model and its sparse Jacobian
 * with the C code written by `huxley-casadi export` (docs/export.md).
 *
 * Input (stdin or the file named on the command line): the arguments of huxley_alg in
 * order -- x (N+1 values: n_0 .. n_{N-1}, gamma), z, stim, l_mtc, v_mtc, t, xb, anchor,
 * p (the parameter vector, Parameters.NAMES order, SI) -- as whitespace-separated
 * numbers; '#' starts a comment to the end of the line (the format of the export's
 * example_input.txt). The sizes come from the generated sparsity functions, so the
 * program works for any grid.
 *
 * Output: "alg <value>" and, for each Jacobian block (alg_x, alg_z, alg_p), a line
 * "<name> <rows> <cols> <nnz>" followed by one "<row> <col> <value>" line per structural
 * nonzero (CasADi stores sparse outputs column-compressed: nonzeros column by column).
 */
#include <stdio.h>
#include <stdlib.h>

#include "huxley.h"

/* next number from the stream, skipping '#' comments; 0 at end of input */
static int read_number(FILE *in, double *value) {
  int c;
  for (;;) {
    c = fgetc(in);
    if (c == EOF) return 0;
    if (c == '#') {
      while (c != '\n' && c != EOF) c = fgetc(in);
      continue;
    }
    if (c == ' ' || c == '\t' || c == '\n' || c == '\r') continue;
    ungetc(c, in);
    return fscanf(in, "%lf", value) == 1;
  }
}

/* CasADi's compressed sparsity patterns: {nrow, ncol, colind[ncol+1], row[nnz]}, or
 * {nrow, ncol, 1} for a dense matrix (colind[0] of a sparse pattern is 0) */
static int sparsity_dense(const casadi_int *sp) { return sp[2] == 1; }

static casadi_int sparsity_nnz(const casadi_int *sp) {
  return sparsity_dense(sp) ? sp[0] * sp[1] : sp[2 + sp[1]];
}

/* print a sparse output as (row, col, value) triplets, nonzeros in storage order */
static void print_sparse(const char *name, const casadi_int *sp, const double *nz) {
  casadi_int nrow = sp[0], ncol = sp[1], col, k, r;
  const casadi_int *colind = sp + 2, *row = sp + 2 + ncol + 1;
  printf("%s %lld %lld %lld\n", name, (long long)nrow, (long long)ncol,
         (long long)sparsity_nnz(sp));
  for (col = 0, k = 0; col < ncol; ++col) {
    if (sparsity_dense(sp)) {
      for (r = 0; r < nrow; ++r, ++k)
        printf("%lld %lld %.17g\n", (long long)r, (long long)col, nz[k]);
    } else {
      for (k = colind[col]; k < colind[col + 1]; ++k)
        printf("%lld %lld %.17g\n", (long long)row[k], (long long)col, nz[k]);
    }
  }
}

int main(int argc, char **argv) {
  FILE *in = stdin;
  casadi_int n_in = huxley_alg_n_in(), n_out, i, k;
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  const casadi_real **arg;
  casadi_real **res, *w, *inputs[16], *outputs[16], alg;
  casadi_int *iw;
  int mem, status = 0;

  if (argc > 1 && !(in = fopen(argv[1], "r"))) {
    fprintf(stderr, "huxley_example: cannot open %s\n", argv[1]);
    return 1;
  }
  if (n_in > 16) return 1;
  /* the inputs: every one dense, sizes from the generated sparsity patterns */
  for (i = 0; i < n_in; ++i) {
    casadi_int nnz = sparsity_nnz(huxley_alg_sparsity_in(i));
    inputs[i] = malloc(sizeof(casadi_real) * (size_t)nnz);
    for (k = 0; k < nnz; ++k) {
      if (!read_number(in, &inputs[i][k])) {
        fprintf(stderr, "huxley_example: input '%s' needs %lld numbers, got %lld\n",
                huxley_alg_name_in(i), (long long)nnz, (long long)k);
        return 1;
      }
    }
  }
  if (in != stdin) fclose(in);

  /* the residual: work arrays sized by the generated _work function */
  huxley_alg_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  arg = malloc(sizeof(*arg) * (size_t)sz_arg);
  res = malloc(sizeof(*res) * (size_t)sz_res);
  iw = malloc(sizeof(*iw) * (size_t)(sz_iw > 0 ? sz_iw : 1));
  w = malloc(sizeof(*w) * (size_t)(sz_w > 0 ? sz_w : 1));
  for (i = 0; i < n_in; ++i) arg[i] = inputs[i];
  res[0] = &alg;
  mem = huxley_alg_checkout();
  status |= huxley_alg(arg, res, iw, w, mem);
  huxley_alg_release(mem);
  printf("alg %.17g\n", alg);
  free(arg); free(res); free(iw); free(w);

  /* its Jacobian: three sparse outputs (alg_x, alg_z, alg_p) */
  huxley_alg_jac_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  arg = malloc(sizeof(*arg) * (size_t)sz_arg);
  res = malloc(sizeof(*res) * (size_t)sz_res);
  iw = malloc(sizeof(*iw) * (size_t)(sz_iw > 0 ? sz_iw : 1));
  w = malloc(sizeof(*w) * (size_t)(sz_w > 0 ? sz_w : 1));
  for (i = 0; i < n_in; ++i) arg[i] = inputs[i];
  n_out = huxley_alg_jac_n_out();
  for (i = 0; i < n_out; ++i) {
    outputs[i] = malloc(sizeof(casadi_real) * (size_t)sparsity_nnz(huxley_alg_jac_sparsity_out(i)));
    res[i] = outputs[i];
  }
  mem = huxley_alg_jac_checkout();
  status |= huxley_alg_jac(arg, res, iw, w, mem);
  huxley_alg_jac_release(mem);
  for (i = 0; i < n_out; ++i) {
    print_sparse(huxley_alg_jac_name_out(i), huxley_alg_jac_sparsity_out(i), outputs[i]);
    free(outputs[i]);
  }
  free(arg); free(res); free(iw); free(w);
  for (i = 0; i < n_in; ++i) free(inputs[i]);
  if (status) fprintf(stderr, "huxley_example: evaluation returned %d\n", status);
  return status ? 2 : 0;
}
