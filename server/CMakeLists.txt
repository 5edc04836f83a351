add_subdirectory(estimator)
add_subdirectory(store)
