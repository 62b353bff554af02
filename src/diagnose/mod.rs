//! Missing-effect discovery: where model and measurement disagree, which named effect explains it.
