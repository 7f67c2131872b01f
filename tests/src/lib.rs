//! What the project's tests share beyond the lab: the site a deployment
//! test makes ([`site`]), a real gateway on an emulated crane
//! ([`emulated`]), the TCP link proxy that delays, stalls and cuts a link
//! ([`proxy`]), the network namespaces of a terminal ([`mesh`]), the
//! cranes' stand-ins of the scale bench ([`stand_in`]), the FMUs the
//! tests build ([`fmu`]), and the programs
//! from outside cargo that some tests need ([`external`]). The harness itself (the loop as processes, the HIL
//! chain, the experiments) is the `lab` crate's.

pub mod emulated;
pub mod external;
pub mod fmu;
pub mod mesh;
pub mod proxy;
pub mod site;
pub mod stand_in;
