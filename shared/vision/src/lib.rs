//! Stereovision by correlation (the paper's four criteria), images, rectification.
