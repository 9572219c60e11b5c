"""The viability kernel (paper Sec. III): VBOC labels and the learned phi(eta, d, b).

    max a'x_0  s.t.  x_{k+1} = f(x_k, u_k),  x_k in X,  u_k in U,  S x_0 = s,  x_M = x_{M-1}   (eq. 5)

with a = [0; d], so that gamma = phi(eta, d, b) is the largest viable twist norm along d.
:mod:`.vboc` (the OCP, sampling, replay), :mod:`.kernel` (phi as data: numpy, CasADi twin,
storage), :mod:`.training` (the torch network and its training loop: the only module importing torch).
"""
