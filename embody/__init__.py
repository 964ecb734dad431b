"""embody: the solids that carry a design's joint axes, their collision sweep and its search.

The stage between synth (the design: lines and angles) and simgen (the models): a design leaves
the solids free (where each link attaches along its axes, where each finger leaves its last
axis, how long each housing is), and this package chooses them so that no two parts touch along
the whole motion, and proves it.
"""
