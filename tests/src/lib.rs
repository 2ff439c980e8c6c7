//! Hardware-in-the-loop tests of the daemon against the simulated dome.
//! **Not built yet** (issue 6): the daemon's capture pipeline does not exist.
