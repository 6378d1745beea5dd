//! The mmap threshold a stage lowers comes back when it ends. Its own test
//! binary with one test: the threshold is set while no other thread
//! allocates.

use alfred_prep::pipeline::memory::{current, set, Threshold, RENDER, RUN};

#[test]
fn a_lowered_threshold_comes_back_and_is_never_raised() {
    if std::env::var_os("MALLOC_MMAP_THRESHOLD_").is_some()
        || std::env::var("GLIBC_TUNABLES").is_ok_and(|t| t.contains("mmap_threshold"))
    {
        // The environment decides: nothing is set.
        assert_eq!(set(RUN), 0);
        assert_eq!(current(), 0);
        return;
    }
    assert_eq!(current(), 0, "nothing set before the first call");
    {
        let _t = Threshold::lowered(RENDER);
        assert_eq!(current(), 0, "a threshold never set is not lowered");
    }
    assert_eq!(set(RUN), 0);
    {
        let _t = Threshold::lowered(RENDER);
        assert_eq!(current(), RENDER);
        {
            // Lower already: left as it is, during and after.
            let _u = Threshold::lowered(RUN);
            assert_eq!(current(), RENDER);
        }
        assert_eq!(current(), RENDER);
    }
    assert_eq!(current(), RUN);
}
