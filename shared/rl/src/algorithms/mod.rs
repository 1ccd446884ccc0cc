//! The learning algorithms, one file each, readable top to bottom.
