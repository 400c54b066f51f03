//! Mechanics: the beam element against independent references, the periodic RVE (stress and
//! tangent against energy and finite differences), hard cases. One test binary per area: every
//! binary links the whole library and faer, and on these machines link time and disk matter.

mod beam_verification;
mod hard_cases;
mod rve;
mod solver_reuse;
