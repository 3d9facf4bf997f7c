"""The joint dehazing and depth network of Lee et al. 2020 (torch is imported only here)."""
