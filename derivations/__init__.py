"""SymPy derivations of the normalized epipolar constraint (Ma, Vidal, Hsu, Sastry 2001).

One module per topic, each with ``derive() -> Section``; ``derivations.generate``
(``nec derive``) writes derivations/out/ (derivations.md, checks.json, errata.md).

References: paper Sections 2, 4, 5; Comment 1.
"""
