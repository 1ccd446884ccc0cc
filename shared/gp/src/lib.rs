//! Online sparse Gaussian processes: kernels, the Csató–Opper online update with a
//! budget of basis vectors, batch refit and hyperparameter fitting. Pure computation;
//! knows nothing of reinforcement learning, processes or files.
