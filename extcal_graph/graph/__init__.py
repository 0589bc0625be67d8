"""The joint factor graph: measurements -> initialise -> build -> solve -> marginals."""
