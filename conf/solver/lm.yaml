max_iterations: 100
relative_error_tol: 1.0e-7
absolute_error_tol: 1.0e-9
verbose: false
