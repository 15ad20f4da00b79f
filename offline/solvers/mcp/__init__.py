"""The thesis's robust formulation solved through its first-order conditions (MCP; thesis
§4.3, eq. 4.23–4.41, relaxation eq. 6.38–6.39).

``MCP(...).build(problem).solve(x0)`` replaces the inner maximisation over (w, θ) by its
discrete first-order conditions and minimises the claimed worst-case cost over u. The
result is ``failed`` (with the reason) when γ is not above the open-loop gain from w
(``gain_check``) or when the answer fails the saddle-point check; with ``theta_rounds``
the certificate's worst θ(t) signals join the game until the gap is below ``gap_tol``.
The formulation and its safeguards are described in docs/solvers.md.

Modules: :mod:`.spec` (settings), :mod:`.transcription` (square transcription, scenarios,
first-order conditions), :mod:`.saddle` (the check after a solve), :mod:`.rounds` (θ(t)
rounds) and :mod:`.solver` (the built solver).
"""
