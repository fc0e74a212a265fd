"""Pure-IGA electrical field (paper Sec. 3): spline potential on volumetric NURBS patches sharing the membrane patch."""
