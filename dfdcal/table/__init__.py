"""The table stage: PSFs -> regularized convolution ratios h3 (eq. 73-82) -> an h3 table.

``solvers``         operators and solvers of eq. (78)-(82): 1-D profile, lift, radial, 2-D
``regularization``  the trade-offs of eq. (81) and their L-curve choice
``sampling``        h1/h2 (and their LSFs) of a lens on the pixel grid
``depth_sigma``     PSF posterior samples propagated to depth (/depth_sigma_m)
``build``           depth grid, default kernel size, ``build_table``
``source``          where the PSFs come from: a psf.h5 or the built-in reference lens
``request``         `dfdcal build-table` as one call: ``TableRequest``, ``build_table_file``
``summary``         the text `dfdcal inspect` prints
"""
