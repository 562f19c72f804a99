//! The scarad daemon and scaractl (not yet implemented: see issue 5).
