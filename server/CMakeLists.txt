add_subdirectory(estimator)
