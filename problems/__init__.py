"""Estimation problems, one module per problem, each built from ``huxley_casadi`` pieces."""
