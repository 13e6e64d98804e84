"""What is optimised: the two-level problem of eqs. (12)-(16) as named pieces, its layout, its
numeric evaluation on a scenario, and the manoeuvre classes of paths.

Every solver and the global search read the problem from here.
"""
