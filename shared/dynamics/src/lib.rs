//! Robots as descriptions: a URDF loaded once at start-up into an immutable
//! model, and fixed-size rigid-body dynamics of its serial chain.
