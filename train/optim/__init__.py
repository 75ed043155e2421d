"""The optimisers: the paper's Adam computed lazily and exactly on the one-hot layer
(``lazy_adam``), the opt-in row-sparse Adam (``sparse_adam``) and the exact sum of a
one-hot row drawn twice (``rows``). They know parameters and gradients, not Q-values.
"""
