"""Stage 2, the physics: the AFM model of chapter 2 and the observers of chapter 5,
written once on generic arithmetic (CasADi SX, sympy, numpy), and the sympy views used
for proofs. No numbers are substituted here; the design stage does that."""
